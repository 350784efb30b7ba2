# Runnable end-to-end examples: examples/<name>/main.cpp becomes
# example_<name> when present (the others are scripts and data).
file(GLOB example_mains CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*/main.cpp)
foreach(src ${example_mains})
  get_filename_component(dir ${src} DIRECTORY)
  get_filename_component(name ${dir} NAME)
  add_executable(example_${name} ${src})
  target_link_libraries(example_${name} PRIVATE scenekb::client CLI11::CLI11 fmt::fmt scenekb_warnings)
endforeach()
