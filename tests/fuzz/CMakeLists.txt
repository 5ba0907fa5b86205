# libFuzzer targets (SOFTARM_FUZZ, built in the clang ASan + UBSan build: scripts/build.sh and
# scripts/test.sh with SANITIZE=address), one per parser that takes outside bytes. Each has its
# seed corpus in corpus/<target>/ (committed: real requests, replies and configs, and the inputs
# of every finding so far) and a short run in the suite: CTest test fuzz_<target>, label fuzz,
# 10 s each. `scripts/fuzz.sh TARGET [SECONDS]` runs one for longer, its corpus growing in this
# build folder (fuzz/corpus/<target>), never in the repository.
set(fuzz_targets requests client_message ndi_reply modbus_response modbus_request igtl lab_config)
set(fuzz_lib_requests softarm_server)
set(fuzz_lib_client_message softarm_server)
set(fuzz_lib_ndi_reply softarm_hardware)
set(fuzz_lib_modbus_response softarm_hardware)
set(fuzz_lib_modbus_request softarm_hardware)
set(fuzz_lib_igtl softarm_hardware)
set(fuzz_lib_lab_config softarm_server)
set(SOFTARM_FUZZ_SECONDS 10 CACHE STRING "Length of each fuzz target's run in the suite (s)")

foreach(name ${fuzz_targets})
  set(target fuzz_${name})
  add_executable(${target} ${name}_fuzz.cpp)
  target_link_libraries(${target} PRIVATE ${fuzz_lib_${name}} softarm_warnings)
  target_compile_options(${target} PRIVATE -fsanitize=fuzzer)
  target_link_options(${target} PRIVATE -fsanitize=fuzzer)
  if(name STREQUAL "modbus_response" OR name STREQUAL "igtl")
    target_link_libraries(${target} PRIVATE PkgConfig::LIBMODBUS softarm_openigtlink)
  endif()
  # New inputs go to a scratch corpus that each run starts empty (the seeds stay as committed);
  # a crash lands in artifacts/ with the target's name, and its log names the file.
  set(scratch ${CMAKE_CURRENT_BINARY_DIR}/ctest-corpus/${name})
  add_test(NAME ${target}
           COMMAND sh -c "rm -rf \"$1\" && mkdir -p \"$1\" \"$2\" && shift 2 && exec \"$@\""
                   sh ${scratch} ${CMAKE_CURRENT_BINARY_DIR}/artifacts
                   $<TARGET_FILE:${target}> -max_total_time=${SOFTARM_FUZZ_SECONDS} -timeout=20
                   -print_final_stats=1 -artifact_prefix=${CMAKE_CURRENT_BINARY_DIR}/artifacts/${name}-
                   ${scratch} ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${name})
  set_tests_properties(${target} PROPERTIES LABELS fuzz TIMEOUT 300)
endforeach()
