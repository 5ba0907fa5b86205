find_package(GTest REQUIRED)
include(GoogleTest)

# libFuzzer's coverage feedback (SOFTARM_FUZZ, top-level CMakeLists.txt) serves the fuzz targets
# and the libraries they link; the test files themselves are left without it (it costs ~13 % of
# their compile time). tests/fuzz adds -fsanitize=fuzzer to its own targets.
get_directory_property(softarm_test_options COMPILE_OPTIONS)
list(REMOVE_ITEM softarm_test_options -fsanitize=fuzzer-no-link)
set_directory_properties(PROPERTIES COMPILE_OPTIONS "${softarm_test_options}")

# Test helpers with heavy dependencies (Beast), compiled once rather than in every test.
add_library(softarm_test_support STATIC server/ws_client.cpp)
target_link_libraries(softarm_test_support PUBLIC softarm_server PRIVATE softarm_warnings)

# One executable per test file; tests/<module>/<unit>_test.cpp.
set(lib_rt softarm_rt)
set(lib_control softarm_control)
set(lib_hardware softarm_hardware)
set(lib_db softarm_db)
set(lib_server softarm_server)
set(lib_closed_loop softarm_server)
# tests/faults: each fault of issue 9 injected into a real `softarm serve` process (label faults).
set(lib_faults softarm_server)
set(serial_tests hardware_emulated_lab_test server_hardware_app_test server_emulate_cli_test
                 faults_hw_ndi_recovery_test faults_hw_ndi_restart_test faults_hw_modbus_watchdog_test
                 faults_hw_modbus_timeouts_test)
set(test_modules rt control hardware db server closed_loop faults)
# A sanitizer build (SOFTARM_SANITIZE) builds and registers only the tests it runs: the modules
# below but closed_loop, and the fuzz targets (README, "Sanitizers and fuzzing", says why the
# closed-loop, benchmark and browser tests are left out).
if(SOFTARM_SANITIZE)
  list(REMOVE_ITEM test_modules closed_loop)
endif()
foreach(module ${test_modules})
  file(GLOB tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${module}/*_test.cpp)
  foreach(src ${tests})
    get_filename_component(name ${src} NAME_WE)
    set(target ${module}_${name})
    add_executable(${target} ${src})
    target_link_libraries(${target} PRIVATE ${lib_${module}} GTest::gtest GTest::gtest_main GTest::gmock
                          softarm_warnings)
    if(module STREQUAL "server" OR module STREQUAL "faults")
      target_link_libraries(${target} PRIVATE softarm_test_support)
    endif()
    # Closed loops in real time against emulators: alone on the machine, they keep their timing.
    set(extra)
    if(target IN_LIST serial_tests)
      set(extra RUN_SERIAL TRUE)
    endif()
    if(module STREQUAL "faults")
      target_compile_definitions(${target} PRIVATE SOFTARM_BIN="$<TARGET_FILE:softarm>"
                                 SOFTARM_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
      add_dependencies(${target} softarm)
    endif()
    gtest_discover_tests(${target} DISCOVERY_TIMEOUT 60 PROPERTIES LABELS ${module} ${extra}
                         WORKING_DIRECTORY ${CMAKE_BINARY_DIR})
  endforeach()
endforeach()

# Tests that look inside what a private dependency of the libraries makes: figures decoded with
# OpenCV's imgcodecs (an independent PNG decoder), the drivers' protocols spoken with libmodbus /
# OpenIGTLink.
foreach(target server_app_test server_lab_flow_test server_plot_test server_png_test
               server_simulate_cli_test server_sweep_cli_test server_tune_cli_test)
  target_link_libraries(${target} PRIVATE softarm_opencv_imgcodecs)
endforeach()
foreach(target hardware_igtl_tracker_test hardware_emulated_lab_test hardware_modbus_output_test
               server_lab_config_test faults_hw_modbus_watchdog_test)
  target_link_libraries(${target} PRIVATE PkgConfig::LIBMODBUS softarm_openigtlink)
endforeach()

# The MCAP tests read files back with their own minimal parser (tests/server/mcap_reader.hpp).
find_package(ZLIB REQUIRED)
foreach(target server_mcap_writer_test server_mcap_export_test server_simulate_cli_test)
  if(TARGET ${target})
    target_link_libraries(${target} PRIVATE PkgConfig::ZSTD ZLIB::ZLIB)
  endif()
endforeach()

if(NOT SOFTARM_SANITIZE)
  add_subdirectory(bench)
endif()
if(SOFTARM_FUZZ)
  add_subdirectory(fuzz)
endif()
target_compile_definitions(server_simulate_cli_test PRIVATE SOFTARM_BIN="$<TARGET_FILE:softarm>")
add_dependencies(server_simulate_cli_test softarm)
target_compile_definitions(server_serve_test PRIVATE SOFTARM_BIN="$<TARGET_FILE:softarm>")
add_dependencies(server_serve_test softarm)
target_compile_definitions(server_lab_flow_test PRIVATE SOFTARM_BIN="$<TARGET_FILE:softarm>")
add_dependencies(server_lab_flow_test softarm)
if(NOT SOFTARM_SANITIZE)
  add_subdirectory(browser)
endif()
target_compile_definitions(server_lab_config_test PRIVATE SOFTARM_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
target_compile_definitions(server_emulate_cli_test PRIVATE SOFTARM_BIN="$<TARGET_FILE:softarm>")
add_dependencies(server_emulate_cli_test softarm)
target_compile_definitions(server_plan_flow_test PRIVATE SOFTARM_BIN="$<TARGET_FILE:softarm>")
add_dependencies(server_plan_flow_test softarm)
if(TARGET closed_loop_paper_scenarios_test)
  target_compile_definitions(closed_loop_paper_scenarios_test PRIVATE SOFTARM_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
endif()
target_compile_definitions(server_sweep_cli_test PRIVATE SOFTARM_BIN="$<TARGET_FILE:softarm>")
add_dependencies(server_sweep_cli_test softarm)
target_compile_definitions(server_path_http_test PRIVATE SOFTARM_BIN="$<TARGET_FILE:softarm>")
add_dependencies(server_path_http_test softarm)
foreach(target server_tune_cli_test server_tune_http_test)
  target_compile_definitions(${target} PRIVATE SOFTARM_BIN="$<TARGET_FILE:softarm>")
  add_dependencies(${target} softarm)
endforeach()

# The module rules (scripts/check_includes.py, ARCHITECTURE.md "Modules"): the tree has no
# forbidden include; and, pointed at tests/include_rules/fixture, the check flags exactly the
# lines marked forbidden there (include_rules_fixture) and so fails (include_rules_fixture_fails).
find_package(Python3 REQUIRED COMPONENTS Interpreter)
add_test(NAME include_rules COMMAND Python3::Interpreter ${CMAKE_SOURCE_DIR}/scripts/check_includes.py
                                    ${CMAKE_SOURCE_DIR})
add_test(NAME include_rules_fixture
         COMMAND Python3::Interpreter ${CMAKE_SOURCE_DIR}/scripts/check_includes.py --expect-marked
                 ${CMAKE_CURRENT_SOURCE_DIR}/include_rules/fixture)
add_test(NAME include_rules_fixture_fails
         COMMAND Python3::Interpreter ${CMAKE_SOURCE_DIR}/scripts/check_includes.py
                 ${CMAKE_CURRENT_SOURCE_DIR}/include_rules/fixture)
set_tests_properties(include_rules_fixture_fails PROPERTIES WILL_FAIL TRUE)
set_tests_properties(include_rules include_rules_fixture include_rules_fixture_fails PROPERTIES LABELS include_rules)

# The layout of every C++ file (.clang-format, scripts/format.sh --check), once, in the full build.
if(NOT SOFTARM_SANITIZE)
  add_test(NAME format_check COMMAND bash ${CMAKE_SOURCE_DIR}/scripts/format.sh --check)
  set_tests_properties(format_check PROPERTIES LABELS lint)
endif()
