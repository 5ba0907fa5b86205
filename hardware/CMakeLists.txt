file(GLOB SOFTARM_HARDWARE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(softarm_hardware STATIC ${SOFTARM_HARDWARE_SOURCES})
target_include_directories(softarm_hardware PUBLIC ${CMAKE_SOURCE_DIR})

# Drivers: Boost.Asio (serial port, headers only), libmodbus (pkg-config), OpenIGTLink 1.11
# (Debian's OpenIGTLinkConfig.cmake names a bare library; find the files directly).
find_package(Boost 1.81 REQUIRED)
find_package(Threads REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBMODBUS REQUIRED IMPORTED_TARGET GLOBAL libmodbus)
find_path(OPENIGTLINK_INCLUDE_DIR igtlClientSocket.h PATH_SUFFIXES openigtlink REQUIRED)
find_library(OPENIGTLINK_LIBRARY OpenIGTLink REQUIRED)
add_library(softarm_openigtlink INTERFACE)
target_include_directories(softarm_openigtlink SYSTEM INTERFACE ${OPENIGTLINK_INCLUDE_DIR})
target_link_libraries(softarm_openigtlink INTERFACE ${OPENIGTLINK_LIBRARY})

# MuJoCo is public: hardware/mjcf.hpp and hardware/sim_plant.hpp hold its types. libmodbus and
# OpenIGTLink appear only in hardware's .cpp files (tests that speak the protocols link them).
target_link_libraries(softarm_hardware
  PUBLIC softarm_control softarm_rt softarm_mujoco Boost::headers Threads::Threads
  PRIVATE PkgConfig::LIBMODBUS softarm_openigtlink softarm_warnings)
