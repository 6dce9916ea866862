# core: algorithms and data, no I/O frameworks (no zmq, sqlite, json, spdlog).
# One static library per module; each module folder owns its CMakeLists.txt.
# Module libraries (in dependency order): mapkeep_common, mapkeep_render, mapkeep_io, mapkeep_sim,
# mapkeep_align, mapkeep_eval, mapkeep_persistence, mapkeep_change, mapkeep_place, mapkeep_pipeline.
set(MAPKEEP_CORE_MODULES common render io sim align eval persistence change place pipeline)
set(MAPKEEP_CORE_TARGETS "")
foreach(module ${MAPKEEP_CORE_MODULES})
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${module}/CMakeLists.txt)
    add_subdirectory(${module})
    list(APPEND MAPKEEP_CORE_TARGETS mapkeep_${module})
  endif()
endforeach()

# mapkeep_core: everything in core, for the layers above.
add_library(mapkeep_core INTERFACE)
target_link_libraries(mapkeep_core INTERFACE ${MAPKEEP_CORE_TARGETS})
