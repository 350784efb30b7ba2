# Perception, one library per stage of a frame's data flow (DESIGN.md):
#
#   frames/        Frame, sources (tum, pcd, pair, tiff, openni2), PCD/PNG decoding
#   segmentation/  support planes and object segments (PCL), their H-S histograms
#   recognition/   LINE-MOD + H-S verification, the model library, training, unknowns
#   world/         temporal filtering (Formula 2), field of view, relations, belief facts
#   src/pipeline   the one place that runs the stages in order (scenekb::perception)
#   sim/           the synthetic renderer and scene descriptions (render: source, training)
#   eval/          the evaluation harness behind scenekb-eval and the tests
#   common/        the shared vocabulary (Status/Result, FactSet): depends on nothing;
#                  prolog/ and server/ link it without linking perception
#
# Each stage is scenekb::perception_<stage>, its public headers in
# <stage>/include/scenekb/perception/<stage>/, private code in <stage>/src/.
# Pure C++: no Prolog, no sockets. PCL stays inside the .cpp files.

add_library(scenekb_common STATIC ${CMAKE_CURRENT_SOURCE_DIR}/common/src/fact_set.cpp)
add_library(scenekb::common ALIAS scenekb_common)
target_include_directories(scenekb_common PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/common/include)
target_link_libraries(scenekb_common PRIVATE scenekb_warnings)
set_target_properties(scenekb_common PROPERTIES POSITION_INDEPENDENT_CODE ON)

# scenekb_perception_stage(<stage> <target_link_libraries arguments>...)
function(scenekb_perception_stage stage)
  set(target scenekb_perception_${stage})
  file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${stage}/src/*.cpp)
  add_library(${target} STATIC ${sources})
  add_library(scenekb::perception_${stage} ALIAS ${target})
  target_include_directories(${target} PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/${stage}/include
                                       PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/${stage}/src)
  target_link_libraries(${target} ${ARGN} PRIVATE fmt::fmt scenekb_warnings)
  set_target_properties(${target} PROPERTIES POSITION_INDEPENDENT_CODE ON)
endfunction()

scenekb_perception_stage(frames
  PUBLIC scenekb::common ${OpenCV_LIBS} Eigen3::Eigen Threads::Threads
  PRIVATE scenekb_pcl PkgConfig::LIBDEFLATE nlohmann_json::nlohmann_json)
target_include_directories(scenekb_perception_frames SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
scenekb_perception_stage(segmentation PUBLIC scenekb::perception_frames PRIVATE scenekb_pcl)
# The segmenter's per-frame loops at -O3 (vectorized and unrolled where -O2
# leaves them; floating point is not reassociated, so the same segments).
target_compile_options(scenekb_perception_segmentation PRIVATE $<$<NOT:$<CONFIG:Debug>>:-O3>)
scenekb_perception_stage(recognition
  PUBLIC scenekb::perception_segmentation PRIVATE nlohmann_json::nlohmann_json)
scenekb_perception_stage(world PUBLIC scenekb::perception_recognition)
scenekb_perception_stage(sim
  PUBLIC scenekb::perception_recognition PRIVATE nlohmann_json::nlohmann_json)

# The pipeline and OpenSource with every scheme (the renderer's render: too).
add_library(scenekb_perception STATIC ${CMAKE_CURRENT_SOURCE_DIR}/src/pipeline.cpp
                                      ${CMAKE_CURRENT_SOURCE_DIR}/src/sources.cpp)
add_library(scenekb::perception ALIAS scenekb_perception)
target_include_directories(scenekb_perception PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(scenekb_perception
  PUBLIC scenekb::perception_world scenekb::perception_recognition
         scenekb::perception_segmentation scenekb::perception_frames
  PRIVATE scenekb::perception_sim fmt::fmt scenekb_warnings)
set_target_properties(scenekb_perception PROPERTIES POSITION_INDEPENDENT_CODE ON)
if(SCENEKB_ROS)  # ros/ adds the ros and rosbag: schemes
  target_link_libraries(scenekb_perception PRIVATE scenekb::ros)
  target_compile_definitions(scenekb_perception PRIVATE SCENEKB_HAVE_ROS)
endif()

scenekb_perception_stage(eval
  PUBLIC scenekb::perception scenekb::perception_sim PRIVATE nlohmann_json::nlohmann_json)

# Every tools/<name>.cpp is an executable called <name> (scenekb-render,
# scenekb-segment, ...).
file(GLOB SCENEKB_PERCEPTION_TOOLS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tools/*.cpp)
foreach(tool_src ${SCENEKB_PERCEPTION_TOOLS})
  get_filename_component(tool ${tool_src} NAME_WE)
  add_executable(${tool} ${tool_src})
  target_link_libraries(${tool} PRIVATE scenekb::perception_eval scenekb::perception_sim
                        scenekb::perception CLI11::CLI11 nlohmann_json::nlohmann_json fmt::fmt
                        scenekb_warnings)
endforeach()
