file(GLOB SOFTARM_HARDWARE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(softarm_hardware STATIC ${SOFTARM_HARDWARE_SOURCES})

# Drivers: Boost.Asio (serial port, headers only), libmodbus (pkg-config), OpenIGTLink 1.11
# (Debian's OpenIGTLinkConfig.cmake names a bare library; find the files directly).
find_package(Boost 1.81 REQUIRED)
find_package(Threads REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBMODBUS REQUIRED IMPORTED_TARGET libmodbus)
find_path(OPENIGTLINK_INCLUDE_DIR igtlClientSocket.h PATH_SUFFIXES openigtlink REQUIRED)
find_library(OPENIGTLINK_LIBRARY OpenIGTLink REQUIRED)
add_library(softarm_openigtlink INTERFACE)
target_include_directories(softarm_openigtlink SYSTEM INTERFACE ${OPENIGTLINK_INCLUDE_DIR})
target_link_libraries(softarm_openigtlink INTERFACE ${OPENIGTLINK_LIBRARY})

target_link_libraries(softarm_hardware
  PUBLIC softarm_control softarm_mujoco Boost::headers Threads::Threads
         PkgConfig::LIBMODBUS softarm_openigtlink
  PRIVATE softarm_warnings)
