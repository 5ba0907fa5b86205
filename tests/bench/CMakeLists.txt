find_package(benchmark REQUIRED)
file(GLOB benches CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_bench.cpp)
foreach(src ${benches})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE softarm_server benchmark::benchmark softarm_warnings)
  # A short smoke run keeps every benchmark compiling and running; real figures: scripts/bench.sh.
  add_test(NAME bench_smoke_${name} COMMAND ${name} --benchmark_min_time=0.01)
  set_tests_properties(bench_smoke_${name} PROPERTIES LABELS bench)
endforeach()
# estop_bench drives a real `softarm serve`.
target_compile_definitions(estop_bench PRIVATE SOFTARM_BIN="$<TARGET_FILE:softarm>")
add_dependencies(estop_bench softarm)
target_link_libraries(estop_bench PRIVATE softarm_test_support)
