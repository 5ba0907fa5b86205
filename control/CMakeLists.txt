# Pure maths: Eigen only, no threads, no I/O.
file(GLOB SOFTARM_CONTROL_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(softarm_control STATIC ${SOFTARM_CONTROL_SOURCES})
target_link_libraries(softarm_control PUBLIC Eigen3::Eigen PRIVATE softarm_warnings)
