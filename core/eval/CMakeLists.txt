# mapkeep_eval: the metrics of docs/metrics.md. GICP registration (align::RunGicp) is used when
# mapkeep_align is part of the build; without it EvaluateMapQuality needs register_to_gt=false
# (the CLI's --no-register).
option(MAPKEEP_EVAL_WITH_ALIGN "Link mapkeep_eval with mapkeep_align for GICP registration" ON)
set(MAPKEEP_EVAL_DEPS mapkeep_common)
set(MAPKEEP_EVAL_GICP OFF)
if(MAPKEEP_EVAL_WITH_ALIGN AND TARGET mapkeep_align)
  set(MAPKEEP_EVAL_GICP ON)
  list(APPEND MAPKEEP_EVAL_DEPS mapkeep_align)
endif()
mapkeep_add_library(mapkeep_eval SOURCES metrics.cpp DEPS ${MAPKEEP_EVAL_DEPS})
if(MAPKEEP_EVAL_GICP)
  target_compile_definitions(mapkeep_eval PRIVATE MAPKEEP_EVAL_HAVE_GICP=1)
endif()
