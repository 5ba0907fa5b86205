# SQLite trial log: schema and migrations, the trial writer thread, CSV/JSON export.
# Depends on control's plain types only (control/types.hpp), the rt handoffs (the writer's ring),
# SQLite3 and nlohmann_json.
find_package(SQLite3 REQUIRED)
find_package(Threads REQUIRED)
file(GLOB SOFTARM_DB_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_library(softarm_db STATIC ${SOFTARM_DB_SOURCES})
target_include_directories(softarm_db PUBLIC ${CMAKE_SOURCE_DIR})
# SQLite is public so tests (and tools) can inspect a database file with the C API.
target_link_libraries(softarm_db PUBLIC softarm_control_types softarm_rt SQLite::SQLite3 Threads::Threads
                      PRIVATE nlohmann_json::nlohmann_json softarm_warnings)
