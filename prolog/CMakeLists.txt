# scenekb::prolog — the embedded SWI-Prolog engine, the KB schema
# (scene.pl), fact sync, history and foreign predicates. Knows only the
# shared vocabulary (scenekb::common: Status, FactSet): no perception, no sockets.
file(GLOB SCENEKB_PROLOG_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(scenekb_prolog STATIC ${SCENEKB_PROLOG_SOURCES})
add_library(scenekb::prolog ALIAS scenekb_prolog)
target_include_directories(scenekb_prolog PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include
                                          PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src)
target_link_libraries(scenekb_prolog
  PUBLIC scenekb::common PkgConfig::SWIPL Threads::Threads
  PRIVATE fmt::fmt SQLite::SQLite3 scenekb_warnings)
# Where scene.pl lives: the source tree (for builds and tests) and the
# install prefix. SCENEKB_PROLOG_DIR at run time overrides both.
target_compile_definitions(scenekb_prolog PRIVATE
  SCENEKB_PROLOG_SOURCE_DIR="${CMAKE_CURRENT_SOURCE_DIR}")

# A fleet's shared history store in PostgreSQL (--history postgresql://...).
if(SCENEKB_POSTGRES)
  target_sources(scenekb_prolog PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/src/postgres/sql_postgres.cpp)
  target_link_libraries(scenekb_prolog PRIVATE PkgConfig::LIBPQ)
  target_compile_definitions(scenekb_prolog PRIVATE SCENEKB_HAVE_POSTGRES=1)
endif()
