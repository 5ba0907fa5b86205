file(GLOB SOFTARM_SERVER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
list(REMOVE_ITEM SOFTARM_SERVER_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/main.cpp)
add_library(softarm_server STATIC ${SOFTARM_SERVER_SOURCES})
target_link_libraries(softarm_server PUBLIC softarm_hardware softarm_db nlohmann_json::nlohmann_json
                      PRIVATE softarm_warnings)
add_executable(softarm main.cpp)
target_link_libraries(softarm PRIVATE softarm_server softarm_warnings)
target_compile_definitions(softarm_server PUBLIC SOFTARM_VERSION="${PROJECT_VERSION}")
