# Pure maths: Eigen only, no threads, no I/O.
# control/types.* (the plain types of a sample, a measurement, a command) are a library of their
# own: the trial log (softarm_db) sees these and nothing else of control.
add_library(softarm_control_types STATIC ${CMAKE_CURRENT_SOURCE_DIR}/types.cpp)
target_include_directories(softarm_control_types PUBLIC ${CMAKE_SOURCE_DIR})
target_link_libraries(softarm_control_types PUBLIC Eigen3::Eigen PRIVATE softarm_warnings)

file(GLOB SOFTARM_CONTROL_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
list(REMOVE_ITEM SOFTARM_CONTROL_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/types.cpp)
add_library(softarm_control STATIC ${SOFTARM_CONTROL_SOURCES})
target_include_directories(softarm_control PUBLIC ${CMAKE_SOURCE_DIR})
target_link_libraries(softarm_control PUBLIC softarm_control_types Eigen3::Eigen PRIVATE softarm_warnings)
