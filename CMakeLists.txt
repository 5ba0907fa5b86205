cmake_minimum_required(VERSION 3.25)
project(softarm VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "" FORCE)
endif()

# Our code builds with warnings as errors; third-party headers come in as SYSTEM.
add_library(softarm_warnings INTERFACE)
target_compile_options(softarm_warnings INTERFACE -Wall -Wextra -Wpedantic -Wshadow -Wconversion -Wold-style-cast
                                                  -Wnon-virtual-dtor -Werror)
# GCC 12 reports maybe-uninitialized inside nlohmann::json's inlined iterators (a known false
# positive of that release); the warning stays on, only its promotion to an error is lifted.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  target_compile_options(softarm_warnings INTERFACE -Wno-error=maybe-uninitialized)
endif()
# clang's -Wconversion also turns on -Wsign-conversion, which GCC's leaves out for C++; both
# compilers check the same conversions (narrowing, float <-> int), not signedness.
if(CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
  target_compile_options(softarm_warnings INTERFACE -Wno-sign-conversion)
endif()

# Sanitizer builds (scripts/test.sh SANITIZE=address|thread, each in its own build folder):
#   address  AddressSanitizer + UndefinedBehaviorSanitizer; every UB check is fatal
#            (-fno-sanitize-recover=all), so a finding fails the test that hit it;
#   thread   ThreadSanitizer.
# Every target of the project is instrumented; Debian's libraries (SQLite, libmodbus, MuJoCo,
# OpenCV, OpenIGTLink) are not. -O1 with frame pointers keeps the reports' stacks whole.
set(SOFTARM_SANITIZE "" CACHE STRING "Sanitizer build: address (ASan + UBSan), thread (TSan), or empty")
set_property(CACHE SOFTARM_SANITIZE PROPERTY STRINGS "" address thread)
# libFuzzer targets (tests/fuzz, CTest label fuzz): clang only, and only in the address build,
# whose ASan + UBSan then check every input.
option(SOFTARM_FUZZ "Build the libFuzzer targets of tests/fuzz (clang, SOFTARM_SANITIZE=address)" OFF)
if(SOFTARM_SANITIZE STREQUAL "address")
  set(softarm_sanitize_flags -fsanitize=address,undefined -fno-sanitize-recover=all)
elseif(SOFTARM_SANITIZE STREQUAL "thread")
  set(softarm_sanitize_flags -fsanitize=thread)
elseif(NOT SOFTARM_SANITIZE STREQUAL "")
  message(FATAL_ERROR "SOFTARM_SANITIZE must be address, thread or empty, not '${SOFTARM_SANITIZE}'")
endif()
if(SOFTARM_SANITIZE)
  add_compile_options(${softarm_sanitize_flags} -O1 -g -fno-omit-frame-pointer)
  add_link_options(${softarm_sanitize_flags})
  # Every executable gets the runtimes' settings (tests/sanitizers/options.cpp).
  add_library(softarm_sanitizer_options OBJECT tests/sanitizers/options.cpp)
  target_compile_definitions(softarm_sanitizer_options PRIVATE
                             SOFTARM_TSAN_SUPPRESSIONS="${CMAKE_SOURCE_DIR}/tests/sanitizers/tsan.supp")
  link_libraries(softarm_sanitizer_options)
endif()
if(SOFTARM_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang" OR NOT SOFTARM_SANITIZE STREQUAL "address")
    message(FATAL_ERROR "SOFTARM_FUZZ needs clang (CXX=clang++) and SOFTARM_SANITIZE=address")
  endif()
  # Coverage feedback for libFuzzer in every library the targets link; only the fuzz targets
  # themselves link libFuzzer's main (-fsanitize=fuzzer, tests/fuzz/CMakeLists.txt).
  add_compile_options(-fsanitize=fuzzer-no-link)
endif()

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
# Debian's mujocoConfig.cmake names qhull's include folder, which libmujoco-dev does not pull
# in; the library and its headers are all we need.
find_path(MUJOCO_INCLUDE_DIR mujoco/mujoco.h REQUIRED)
find_library(MUJOCO_LIBRARY mujoco REQUIRED)
add_library(softarm_mujoco INTERFACE)
target_include_directories(softarm_mujoco SYSTEM INTERFACE ${MUJOCO_INCLUDE_DIR})
target_link_libraries(softarm_mujoco INTERFACE ${MUJOCO_LIBRARY})
find_package(nlohmann_json 3.10 REQUIRED)

# No global include path: each library names its own (the repository root, as includes are written
# "control/x.hpp") and links what it may use, so the layering below is in the targets:
#   softarm_control_types (control/types.*: Eigen) <- softarm_control (Eigen only)
#   softarm_control_types <- softarm_db;  softarm_control <- softarm_hardware <- softarm_server
#   softarm_rt (rt/handoff.hpp, header-only) <- softarm_hardware, softarm_db
# scripts/check_includes.py (CTest test include_rules) fails on an #include across another edge.
add_subdirectory(rt)
add_subdirectory(control)
add_subdirectory(hardware)
add_subdirectory(db)
add_subdirectory(server)

include(CTest)
if(BUILD_TESTING)
  add_subdirectory(tests)
endif()
