# mapkeep_align: multi-view projection (LLMF) coarse alignment, GICP fine alignment, quality
# gate. gicp.cpp is the only TU that includes PCL registration headers.
mapkeep_add_library(mapkeep_align
  SOURCES gicp.cpp projection.cpp ransac.cpp aligner.cpp
  DEPS mapkeep_common mapkeep_render mapkeep_pcl mapkeep_opencv)
# GCC 12 reports -Warray-bounds false positives inside PCL's inlined SVD estimation (Eigen
# packet loads on a Vector3f); they are not in our code.
set_source_files_properties(gicp.cpp PROPERTIES COMPILE_OPTIONS "-Wno-array-bounds;-Wno-stringop-overflow")
