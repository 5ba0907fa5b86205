file(GLOB SOFTARM_SERVER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
list(REMOVE_ITEM SOFTARM_SERVER_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/main.cpp)
add_library(softarm_server STATIC ${SOFTARM_SERVER_SOURCES})
target_include_directories(softarm_server PUBLIC ${CMAKE_SOURCE_DIR})
# OpenCV's CMake package comes with Debian's libopencv-dev, which pulls in every module; the three
# module packages we need ship only headers and libraries, so find those when the package is absent.
# The server draws with core + imgproc (softarm_opencv) and encodes PNGs itself (server/png.*):
# imgcodecs maps ~140 shared libraries (GDAL, ...) at startup, so only the tests that decode
# figures with it link softarm_opencv_imgcodecs.
find_package(OpenCV QUIET COMPONENTS core imgproc imgcodecs)
add_library(softarm_opencv INTERFACE)
add_library(softarm_opencv_imgcodecs INTERFACE)
if(OpenCV_FOUND)
  target_include_directories(softarm_opencv SYSTEM INTERFACE ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(softarm_opencv INTERFACE opencv_core opencv_imgproc)
  target_link_libraries(softarm_opencv_imgcodecs INTERFACE softarm_opencv opencv_imgcodecs)
else()
  find_path(OPENCV_INCLUDE_DIR opencv2/core.hpp PATH_SUFFIXES opencv4 REQUIRED)
  find_library(OPENCV_CORE_LIBRARY opencv_core REQUIRED)
  find_library(OPENCV_IMGPROC_LIBRARY opencv_imgproc REQUIRED)
  find_library(OPENCV_IMGCODECS_LIBRARY opencv_imgcodecs REQUIRED)
  target_include_directories(softarm_opencv SYSTEM INTERFACE ${OPENCV_INCLUDE_DIR})
  target_link_libraries(softarm_opencv INTERFACE ${OPENCV_IMGPROC_LIBRARY} ${OPENCV_CORE_LIBRARY})
  target_link_libraries(softarm_opencv_imgcodecs INTERFACE softarm_opencv ${OPENCV_IMGCODECS_LIBRARY})
endif()
# OpenCV is private: only server/plot.cpp includes it (tests that decode figures link it).
target_link_libraries(softarm_server PUBLIC softarm_hardware softarm_db nlohmann_json::nlohmann_json
                      PRIVATE softarm_opencv softarm_warnings)
add_executable(softarm main.cpp)
target_link_libraries(softarm PRIVATE softarm_server softarm_warnings)
target_compile_definitions(softarm_server PUBLIC SOFTARM_VERSION="${PROJECT_VERSION}")
target_compile_definitions(softarm_server PRIVATE SOFTARM_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
find_package(Boost 1.81 REQUIRED)
find_package(Threads REQUIRED)
target_link_libraries(softarm_server PUBLIC Boost::headers Threads::Threads)
# MCAP export (server/mcap_writer.cpp): zstd chunks, zlib's CRC-32.
find_package(PkgConfig REQUIRED)
pkg_check_modules(ZSTD REQUIRED IMPORTED_TARGET GLOBAL libzstd)
find_package(ZLIB REQUIRED)
target_link_libraries(softarm_server PRIVATE PkgConfig::ZSTD ZLIB::ZLIB)
