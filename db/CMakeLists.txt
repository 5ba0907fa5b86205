file(GLOB SOFTARM_DB_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(softarm_db STATIC ${SOFTARM_DB_SOURCES})
target_link_libraries(softarm_db PUBLIC softarm_control PRIVATE softarm_warnings)
