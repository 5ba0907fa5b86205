find_package(GTest REQUIRED)
include(GoogleTest)

# One executable per test file; tests/<module>/<unit>_test.cpp.
set(lib_control softarm_control)
set(lib_hardware softarm_hardware)
set(lib_db softarm_db)
set(lib_server softarm_server)
set(lib_closed_loop softarm_server)
foreach(module control hardware db server closed_loop)
  file(GLOB tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${module}/*_test.cpp)
  foreach(src ${tests})
    get_filename_component(name ${src} NAME_WE)
    set(target ${module}_${name})
    add_executable(${target} ${src})
    target_link_libraries(${target} PRIVATE ${lib_${module}} GTest::gtest GTest::gtest_main GTest::gmock
                          softarm_warnings)
    gtest_discover_tests(${target} DISCOVERY_TIMEOUT 60 PROPERTIES LABELS ${module}
                         WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
  endforeach()
endforeach()

add_subdirectory(bench)
target_compile_definitions(server_simulate_cli_test PRIVATE SOFTARM_BIN="$<TARGET_FILE:softarm>")
add_dependencies(server_simulate_cli_test softarm)
target_compile_definitions(server_serve_test PRIVATE SOFTARM_BIN="$<TARGET_FILE:softarm>")
add_dependencies(server_serve_test softarm)
target_compile_definitions(server_lab_flow_test PRIVATE SOFTARM_BIN="$<TARGET_FILE:softarm>")
add_dependencies(server_lab_flow_test softarm)
