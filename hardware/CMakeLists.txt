file(GLOB SOFTARM_HARDWARE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(softarm_hardware STATIC ${SOFTARM_HARDWARE_SOURCES})
target_link_libraries(softarm_hardware PUBLIC softarm_control softarm_mujoco PRIVATE softarm_warnings)
