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
# The MCAP budget is for 1 M samples (filled and exported ~10 times: minutes); the smoke run uses 20k.
set_tests_properties(bench_smoke_mcap_bench PROPERTIES ENVIRONMENT SOFTARM_MCAP_BENCH_SAMPLES=20000)
# estop_bench drives a real `softarm serve`.
target_compile_definitions(estop_bench PRIVATE SOFTARM_BIN="$<TARGET_FILE:softarm>")
add_dependencies(estop_bench softarm)
target_link_libraries(estop_bench PRIVATE softarm_test_support)
# startup_bench runs `softarm --help`.
target_compile_definitions(startup_bench PRIVATE SOFTARM_BIN="$<TARGET_FILE:softarm>")
add_dependencies(startup_bench softarm)
