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
target_compile_options(softarm_warnings INTERFACE -Wall -Wextra -Wpedantic -Werror)
# GCC 12 reports maybe-uninitialized inside nlohmann::json's inlined iterators (a known false
# positive of that release); the warning stays on, only its promotion to an error is lifted.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  target_compile_options(softarm_warnings INTERFACE -Wno-error=maybe-uninitialized)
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

include_directories(${CMAKE_SOURCE_DIR})

add_subdirectory(control)
add_subdirectory(hardware)
add_subdirectory(db)
add_subdirectory(server)

include(CTest)
if(BUILD_TESTING)
  add_subdirectory(tests)
endif()
