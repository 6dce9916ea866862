// mapkeep process --prior PRIOR --session SESSION --out DIR [--config FILE] [--json]
// Runs core/pipeline (ingest -> align -> session map -> persistence -> change -> update) and
// writes lifelong_map.pcd, delta_map.pcd, static_prior.pcd, static_session.pcd, report.json.
// The JSON config is parsed here (core never sees JSON); unknown keys are errors.
#include <chrono>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>

#include "client/cli.h"
#include "client/map_source.h"
#include "core/io/cloud_io.h"
#include "core/pipeline/process.h"
#include "core/pipeline/region.h"

namespace mapkeep::cli {
namespace {

using nlohmann::json;
namespace fs = std::filesystem;

constexpr const char* kConfigHelp = R"(Config (--config FILE, JSON; every key optional, unknown keys are errors):
  {"ingest": {"min_range_m", "max_range_m", "voxel_size_m"},
   "align": {"prefilter_voxel_m", "full_resolution_fine", "full_resolution_max_source_points",
             "full_resolution_crop_cell_m", "min_overlap", "min_overlap_area_m2", "min_inlier_ratio",
             "min_structure_inlier_ratio", "min_structure_inlier_area_m2", "max_rmse_m", "use_guess", "coarse_if_guess_fails",
             "locate_if_no_guess"},
   "persistence": {"remove_dynamic", "remove_moving_classes", "voxel_m", "dynamic_pass_ratio", "beta", "gamma",
                   "label_transfer_radius_m", "remove_isolated_movable", "isolated_vote_ratio",
                   "overlap_distance_m", "same_object_overlap", "surface_plane_radius_m",
                   "prior_overlap_distance_m", "prior_same_object_overlap", "max_object_length_m",
                   "max_object_shift_m", "min_object_shift_m", "shift_significance_chi2",
                   "min_shift_constraints", "restore_dynamic_radius_m"},
   "change": {"detector": "voxel"|"image", "voxel_size_m", "tau_d_m", "absent_distance_m",
              "tau_normal_cos", "use_labels", "coexist": "keep_prior"|"keep_session"|
              "merge_by_density", "min_observed_fraction", "delta_includes_emerging",
              "ground_labels_equal", "min_through", "through_over_hit", "merge_subdivisions",
              "complete_objects", "completion_min_obsolete", "completion_max_unchanged",
              "emerging_behind_m"},
   "views": {"pixel_deg", "min_range_m", "max_range_m", "range_margin_m", "min_incidence_deg",
             "no_return_through", "no_return_range_m", "no_return_bin_deg", "no_return_guard_bins",
             "through_radius_m"},
   "rays": {"voxel_size_m", "min_range_m", "max_range_m", "free_margin_voxels",
            "cast_no_return_rays", "no_return_range_m", "no_return_bin_deg"},
   "image": {"resolution_m", "min_height_change_m", "adaptive_k", "neighbourhood_px",
             "ground_window_px", "morph_kernel_px", "open_kernel_px", "min_area_px",
             "point_height_margin_m", "kind": "classical"|"learned", "onnx_model_path",
             "learned_threshold"},
   "num_threads": 0,
   "stream_chunk_points": 5000000}   (longer sessions are processed in chunks of scans; 0 = never)
Outputs in --out: lifelong_map.pcd (x y z label change), delta_map.pcd (obsolete + emerging
points, x y z label change), static_prior.pcd, static_session.pcd (map frame), report.json.
With an initial guess, only the region the session can observe (its footprint grown by its sensor
range, report.json "region") is read from a store version or a map file, processed and written;
--whole-prior processes and writes the whole prior.)";

struct ProcessOpts {
  std::string prior, session, out, config, detector, prior_time;
  bool whole_prior = false;
};

// Reads `obj` into a params struct: fn(key, value) returns false for unknown keys.
Status Section(const json& root, const char* name,
               const std::function<bool(const std::string&, const json&)>& fn) {
  if (!root.contains(name)) return Status::Ok();
  const json& obj = root.at(name);
  if (!obj.is_object()) return Status::InvalidArgument(std::string("config: \"") + name + "\" must be an object");
  for (auto it = obj.begin(); it != obj.end(); ++it) {
    try {
      if (!fn(it.key(), it.value()))
        return Status::InvalidArgument(std::string("config: unknown key \"") + name + "." + it.key() + "\"");
    } catch (const json::exception& e) {
      return Status::InvalidArgument(std::string("config: \"") + name + "." + it.key() + "\": " + e.what());
    }
  }
  return Status::Ok();
}

template <typename T>
bool Set(const std::string& key, const char* want, const json& v, T& dst) {
  if (key != want) return false;
  dst = v.get<T>();
  return true;
}

Status ParseConfig(const std::string& path, pipeline::ProcessParams& p) {
  std::ifstream f(path);
  if (!f) return Status::NotFound(path + ": cannot open config");
  json root;
  try {
    f >> root;
  } catch (const json::exception& e) {
    return Status::InvalidArgument(path + ": not valid JSON (" + e.what() + ")");
  }
  if (!root.is_object()) return Status::InvalidArgument(path + ": the config must be a JSON object");
  static const std::vector<std::string> kTop = {"ingest", "align", "persistence", "change", "rays", "views", "image",
                                                "num_threads", "stream_chunk_points"};
  for (auto it = root.begin(); it != root.end(); ++it)
    if (std::find(kTop.begin(), kTop.end(), it.key()) == kTop.end())
      return Status::InvalidArgument(path + ": unknown key \"" + it.key() + "\"");
  if (root.contains("num_threads")) p.num_threads = root["num_threads"].get<int>();
  if (root.contains("stream_chunk_points")) p.stream_chunk_points = root["stream_chunk_points"].get<size_t>();
  auto ctx = [&](Status s) { return s.ok() ? s : s.WithContext(path); };
  MAPKEEP_RETURN_IF_ERROR(ctx(Section(root, "ingest", [&](const std::string& k, const json& v) {
    return Set(k, "min_range_m", v, p.ingest.min_range_m) || Set(k, "max_range_m", v, p.ingest.max_range_m) ||
           Set(k, "voxel_size_m", v, p.ingest.voxel_size_m);
  })));
  MAPKEEP_RETURN_IF_ERROR(ctx(Section(root, "align", [&](const std::string& k, const json& v) {
    return Set(k, "prefilter_voxel_m", v, p.align.prefilter_voxel_m) ||
           Set(k, "full_resolution_fine", v, p.align.full_resolution_fine) ||
           Set(k, "full_resolution_max_source_points", v, p.align.full_resolution_max_source_points) ||
           Set(k, "full_resolution_crop_cell_m", v, p.align.full_resolution_crop_cell_m) ||
           Set(k, "min_overlap", v, p.align.gate.min_overlap) ||
           Set(k, "min_overlap_area_m2", v, p.align.gate.min_overlap_area_m2) ||
           Set(k, "min_inlier_ratio", v, p.align.gate.min_inlier_ratio) ||
           Set(k, "min_structure_inlier_ratio", v, p.align.gate.min_structure_inlier_ratio) ||
           Set(k, "min_structure_inlier_area_m2", v, p.align.gate.min_structure_inlier_area_m2) ||
           Set(k, "max_rmse_m", v, p.align.gate.max_rmse_m) || Set(k, "use_guess", v, p.align.use_guess) ||
           Set(k, "coarse_if_guess_fails", v, p.align.coarse_if_guess_fails) ||
           Set(k, "locate_if_no_guess", v, p.locate_if_no_guess);
  })));
  MAPKEEP_RETURN_IF_ERROR(ctx(Section(root, "persistence", [&](const std::string& k, const json& v) {
    return Set(k, "remove_dynamic", v, p.persistence.remove_dynamic) ||
           Set(k, "remove_moving_classes", v, p.persistence.remove_moving_classes) ||
           Set(k, "voxel_m", v, p.persistence.voxel_m) || Set(k, "beta", v, p.persistence.beta) ||
           Set(k, "dynamic_pass_ratio", v, p.persistence.dynamic_pass_ratio) ||
           Set(k, "gamma", v, p.persistence.gamma) ||
           Set(k, "label_transfer_radius_m", v, p.persistence.label_transfer_radius_m) ||
           Set(k, "remove_isolated_movable", v, p.persistence.remove_isolated_movable) ||
           Set(k, "isolated_vote_ratio", v, p.persistence.isolated_vote_ratio) ||
           Set(k, "overlap_distance_m", v, p.persistence.overlap_distance_m) ||
           Set(k, "same_object_overlap", v, p.persistence.same_object_overlap) ||
           Set(k, "surface_plane_radius_m", v, p.persistence.surface_plane_radius_m) ||
           Set(k, "prior_overlap_distance_m", v, p.persistence.prior_overlap_distance_m) ||
           Set(k, "prior_same_object_overlap", v, p.persistence.prior_same_object_overlap) ||
           Set(k, "max_object_length_m", v, p.persistence.max_object_length_m) ||
           Set(k, "max_object_shift_m", v, p.persistence.max_object_shift_m) ||
           Set(k, "min_object_shift_m", v, p.persistence.min_object_shift_m) ||
           Set(k, "shift_significance_chi2", v, p.persistence.shift_significance_chi2) ||
           Set(k, "min_shift_constraints", v, p.persistence.min_shift_constraints) ||
           Set(k, "restore_dynamic_radius_m", v, p.persistence.restore_dynamic_radius_m);
  })));
  Status inner = Status::Ok();
  MAPKEEP_RETURN_IF_ERROR(ctx(Section(root, "change", [&](const std::string& k, const json& v) {
    if (k == "detector") {
      auto d = pipeline::ParseDetector(v.get<std::string>());
      if (!d.ok()) inner = d.status(); else p.detector = *d;
      return true;
    }
    if (k == "coexist") {
      auto c = change::ParseCoexistPolicy(v.get<std::string>());
      if (!c.ok()) inner = c.status(); else p.voxel.coexist = *c;
      return true;
    }
    auto& c = p.voxel;
    return Set(k, "voxel_size_m", v, c.voxel_size_m) || Set(k, "tau_d_m", v, c.tau_d_m) ||
           Set(k, "absent_distance_m", v, c.absent_distance_m) || Set(k, "tau_normal_cos", v, c.tau_normal_cos) ||
           Set(k, "use_labels", v, c.use_labels) || Set(k, "min_observed_fraction", v, c.min_observed_fraction) ||
           Set(k, "delta_includes_emerging", v, c.delta_includes_emerging) ||
           Set(k, "ground_labels_equal", v, c.ground_labels_equal) || Set(k, "min_through", v, c.min_through) ||
           Set(k, "through_over_hit", v, c.through_over_hit) || Set(k, "merge_subdivisions", v, c.merge_subdivisions) ||
           Set(k, "complete_objects", v, c.complete_objects) ||
           Set(k, "emerging_behind_m", v, c.emerging_behind_m) ||
           Set(k, "completion_min_obsolete", v, c.completion_min_obsolete) ||
           Set(k, "completion_max_unchanged", v, c.completion_max_unchanged);
  })));
  MAPKEEP_RETURN_IF_ERROR(ctx(inner));
  MAPKEEP_RETURN_IF_ERROR(ctx(Section(root, "rays", [&](const std::string& k, const json& v) {
    auto& r = p.rays;
    return Set(k, "voxel_size_m", v, r.voxel_size_m) || Set(k, "min_range_m", v, r.min_range_m) ||
           Set(k, "max_range_m", v, r.max_range_m) || Set(k, "free_margin_voxels", v, r.free_margin_voxels) ||
           Set(k, "cast_no_return_rays", v, r.cast_no_return_rays) ||
           Set(k, "no_return_range_m", v, r.no_return_range_m) || Set(k, "no_return_bin_deg", v, r.no_return_bin_deg);
  })));
  MAPKEEP_RETURN_IF_ERROR(ctx(Section(root, "views", [&](const std::string& k, const json& v) {
    auto& w = p.views;
    return Set(k, "pixel_deg", v, w.pixel_deg) || Set(k, "min_range_m", v, w.min_range_m) ||
           Set(k, "max_range_m", v, w.max_range_m) || Set(k, "range_margin_m", v, w.range_margin_m) ||
           Set(k, "min_incidence_deg", v, w.min_incidence_deg) ||
           Set(k, "no_return_through", v, w.no_return_through) ||
           Set(k, "no_return_range_m", v, w.no_return_range_m) || Set(k, "no_return_bin_deg", v, w.no_return_bin_deg) ||
           Set(k, "no_return_guard_bins", v, w.no_return_guard_bins) || Set(k, "through_radius_m", v, w.through_radius_m);
  })));
  MAPKEEP_RETURN_IF_ERROR(ctx(Section(root, "image", [&](const std::string& k, const json& v) {
    auto& im = p.image;
    if (k == "kind") {
      const std::string s = v.get<std::string>();
      if (s == "classical") im.kind = change::ImageDetectorKind::kClassical;
      else if (s == "learned") im.kind = change::ImageDetectorKind::kLearned;
      else inner = Status::InvalidArgument("image.kind \"" + s + "\": expected classical or learned");
      return true;
    }
    return Set(k, "resolution_m", v, im.resolution_m) || Set(k, "min_height_change_m", v, im.min_height_change_m) ||
           Set(k, "adaptive_k", v, im.adaptive_k) || Set(k, "neighbourhood_px", v, im.neighbourhood_px) ||
           Set(k, "ground_window_px", v, im.ground_window_px) || Set(k, "morph_kernel_px", v, im.morph_kernel_px) ||
           Set(k, "open_kernel_px", v, im.open_kernel_px) || Set(k, "min_area_px", v, im.min_area_px) ||
           Set(k, "point_height_margin_m", v, im.point_height_margin_m) ||
           Set(k, "onnx_model_path", v, im.onnx_model_path) || Set(k, "learned_threshold", v, im.learned_threshold);
  })));
  return ctx(inner);
}

json CountsJson(const change::ClassCounts& c) {
  json j = json::object();
  for (int k = 1; k < kNumChangeClasses; ++k) j[ChangeClassName(static_cast<ChangeClass>(k))] = c[k];
  return j;
}

json ReportJson(const pipeline::ProcessReport& r, const pipeline::ProcessParams& p) {
  const auto m = ToRowMajor16(r.T_map_session);
  json j;
  j["format"] = "mapkeep-process-report/1";
  j["T_map_session"] = std::vector<double>(m.begin(), m.end());
  const auto& a = r.alignment;
  j["alignment"] = {{"accepted", a.accepted}, {"path", a.path}, {"rejection_reason", a.rejection_reason},
                    {"fitness", a.fitness}, {"inlier_ratio", a.inlier_ratio}, {"rmse_m", a.rmse_m},
                    {"overlap", a.overlap}, {"overlap_area_m2", a.overlap_area_m2},
                    {"structure_inlier_ratio", a.structure_inlier_ratio},
                    {"structure_inlier_area_m2", a.structure_inlier_area_m2},
                    {"session_inlier_ratio", a.session_inlier_ratio},
                    {"session_structure_inlier_ratio", a.session_structure_inlier_ratio},
                    {"iterations", a.iterations}, {"converged", a.converged}};
  if (r.locate.tried || !r.locate.note.empty()) {
    const auto lm = ToRowMajor16(r.locate.T_map_session);
    j["alignment"]["locate"] = {{"tried", r.locate.tried}, {"accepted", r.locate.accepted},
                                {"places", r.locate.places}, {"keyframes", r.locate.keyframes},
                                {"candidates", r.locate.candidates}, {"accepted_rank", r.locate.accepted_rank},
                                {"screen_share", r.locate.screen_share}, {"seconds", r.locate.seconds},
                                {"note", r.locate.note}};
    if (r.locate.accepted) j["alignment"]["locate"]["T_map_session"] = std::vector<double>(lm.begin(), lm.end());
  }
  json clusters = json::array();
  for (const auto& c : r.clusters)
    clusters.push_back({{"id", c.id}, {"map", c.in_prior ? "prior" : "session"}, {"class", c.semantic_class},
                        {"points", c.num_points}, {"centroid_m", {c.centroid_m.x(), c.centroid_m.y(), c.centroid_m.z()}},
                        {"posterior_static", c.posterior}, {"decision", c.mpe_state ? "static" : "quasi_static"},
                        {"associated", c.associated}});
  if (r.stream_chunks)
    j["stream"] = {{"chunks", r.stream_chunks}, {"chunk_points", p.stream_chunk_points},
                   {"peak_points_held", r.peak_points_held}, {"summary_points", r.stream_summary_points},
                   {"map_points_after_chunk", r.stream_map_points},
                   {"session_points_removed_later", r.stream_session_points_removed_later}};
  j["persistence"] = {{"clusters", clusters}, {"dynamic_removed", r.dynamic_removed},
                      {"moving_class_removed", r.moving_class_removed},
                      {"isolated_movable_removed", r.isolated_movable_removed},
                      {"dynamic_restored", r.dynamic_restored},
                      {"prior_quasi_static_removed", r.prior_quasi_static_removed},
                      {"prior_in_session_removed", r.prior_in_session_removed},
                      {"session_quasi_static_removed", r.session_quasi_static_removed},
                      {"prior_unobserved_restored", r.prior_unobserved_restored}};
  j["change"] = {{"detector", r.detector},
                 {"session_observed_region", r.session_observed_region},
                 {r.detector == "voxel" ? "prior_voxels" : "prior_points", CountsJson(r.prior_voxel_counts)},
                 {r.detector == "voxel" ? "session_voxels" : "session_points", CountsJson(r.session_voxel_counts)},
                 {"lifelong_points", CountsJson(r.lifelong_point_counts)},
                 {"delta_points", CountsJson(r.delta_point_counts)},
                 {"change_area_ratio", r.change_area_ratio},
                 {"objects_completed", r.objects_completed},
                 {"voxels_completed", r.voxels_completed},
                 {"changed_without_sight", r.changed_without_sight},
                 {"band_seen_through", r.band_seen_through},
                 {"emerging_without_prior_behind", r.emerging_without_prior_behind},
                 {"emerging_seen_free", r.emerging_seen_free},
                 {"emerging_exposed", r.emerging_exposed},
                 {"emerging_by_object", r.emerging_by_object},
                 {"voxel_size_m", p.voxel.voxel_size_m},
                 {"coexist_policy", change::CoexistPolicyName(p.voxel.coexist)}};
  j["points"] = {{"prior", r.prior_points}, {"session", r.session_points},
                 {"static_prior", r.static_prior_points}, {"static_session", r.static_session_points},
                 {"lifelong", r.lifelong_points}, {"delta", r.delta_points}};
  json stages = json::array();
  for (const auto& t : r.timings) {
    json st = {{"stage", t.stage}, {"seconds", t.seconds}, {"points", t.points}, {"points_per_s", t.points_per_s}};
    if (t.cpu_seconds >= 0) st["cpu_seconds"] = t.cpu_seconds;
    stages.push_back(std::move(st));
  }
  j["timings"] = {{"stages", stages}, {"total_seconds", r.total_seconds}, {"points_per_s", r.points_per_s}};
  j["peak_rss_bytes"] = r.peak_rss_bytes;
  j["timeline"] = {{"prior_time_s", r.prior_time_s}, {"session_start_s", r.session_start_s}};
  return j;
}

// Keeps only x y z label change (the lifelong/delta file contract).
PointCloud XyzLabelChange(PointCloud c) {
  c.RemoveFields(kAllFields & ~(static_cast<FieldMask>(Field::kLabel) | static_cast<FieldMask>(Field::kChange)));
  c.AddFields(Field::kLabel | Field::kChange);
  return c;
}

int RunProcessCmd(const ProcessOpts& o, const Globals& g) {
  pipeline::ProcessParams params;
  if (!o.config.empty()) {
    const Status st = ParseConfig(o.config, params);
    if (!st.ok()) return PrintError(g, st);
  }
  if (!o.detector.empty()) {
    auto d = pipeline::ParseDetector(o.detector);
    if (!d.ok()) return PrintError(g, d.status());
    params.detector = *d;
  }
  if (!o.prior_time.empty()) {
    auto t = pipeline::ParseIsoTimeS(o.prior_time);
    if (!t.ok()) return PrintError(g, t.status().WithContext("--prior-time"));
    params.prior_time_s = *t;
  }
  std::error_code ec;
  fs::create_directories(o.out, ec);
  if (ec) return PrintError(g, Status::IoError(o.out + ": cannot create (" + ec.message() + ")"));
  ProgressBar bar(g, "process");
  const auto t0 = std::chrono::steady_clock::now();
  bar.Update(0.0, "ingest session");
  // A session directory is read scan by scan: held whole when it fits in one chunk, else
  // summarised and processed in chunks (ProcessParams::stream_chunk_points, issue 22).
  auto streamed = pipeline::LoadSessionForProcess(o.session, params);
  if (!streamed.ok()) return PrintError(g, streamed.status().WithContext("session"));
  const pipeline::MapInput* session = &streamed->input;  // whole, or the summary when streamed
  auto since = [](std::chrono::steady_clock::time_point t) {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t).count();
  };
  double ingest_s = since(t0);
  // Region-scoped processing (issue 22): with a guess, only the prior's part the session can
  // observe is read (a store version: only the tiles overlapping the region; a map file: cropped
  // right after it is read) — the session's footprint grown by its sensor range
  // (pipeline::SessionRegion, the daemon's rule). A prior session directory (one session, its
  // scans needed whole for its cleaning) and a session without a guess (the global search needs
  // the whole map) read everything, as does --whole-prior.
  std::error_code ec_dir;
  const bool prior_is_dir = fs::is_directory(o.prior, ec_dir);
  std::optional<Isometry3d> where = session->initial_guess;
  json region_doc = nullptr;
  Result<pipeline::MapInput> prior = Status::Internal("prior not read");
  std::optional<pipeline::ProcessOutput> processed;
  for (int attempt = 0; attempt < 2 && !processed; ++attempt) {
    std::optional<Eigen::AlignedBox2d> region;
    if (where && !o.whole_prior && !prior_is_dir)
      region = pipeline::SessionRegion(*session, *where, params.align_prior_crop_margin_m);
    bar.Update(0.01, "ingest prior");
    std::optional<BBox2> bbox;
    if (region) bbox = BBox2{region->min().x(), region->min().y(), region->max().x(), region->max().y()};
    const auto tp = std::chrono::steady_clock::now();
    auto src = MapSource::Resolve(g, o.prior, "--prior", bbox);
    if (!src.ok()) return PrintError(g, src.status());
    std::string how = "store tiles overlapping the box";
    size_t loaded = 0;
    if (region && !src->ref()) {
      // A map file: streamed when its format allows (only the region's points are kept), else
      // read whole and cropped at once.
      auto in_box = ReadMapFileInBox(src->path(), *bbox);
      if (!in_box.ok()) return PrintError(g, in_box.status().WithContext("prior"));
      how = in_box->streamed ? "map file streamed, only the region's points kept"
                             : "map file read whole (" + in_box->why_whole + "), cropped after reading";
      loaded = in_box->points_in_file;
      prior = pipeline::MapInputFromCloud(std::move(in_box->cloud), src->path());
      prior->points_read = in_box->points_in_file;
      prior->dropped_invalid = in_box->dropped_non_finite;
    } else {
      prior = pipeline::LoadMapInput(src->path(), params.ingest);
      if (!prior.ok()) return PrintError(g, prior.status().WithContext("prior"));
      loaded = prior->cloud.size();
    }
    ingest_s += since(tp);
    if (region)
      region_doc = {{"box", {region->min().x(), region->min().y(), region->max().x(), region->max().y()}},
                    {"source", how}, {"prior_points_loaded", loaded}, {"prior_points_in_region", prior->cloud.size()},
                    {"reread", attempt}};
    else
      region_doc = {{"box", nullptr},
                    {"why", o.whole_prior ? "--whole-prior"
                            : prior_is_dir ? "the prior is a session directory"
                                           : "the session has no initial guess"}};
    auto out = pipeline::RunProcess(*prior, *streamed, params,
                                    [&bar](double f, const char* stage) { bar.Update(0.02 + 0.9 * f, stage); });
    if (!out.ok()) {
      bar.Finish();
      return PrintError(g, out.status());
    }
    if (region && attempt == 0 &&
        !pipeline::BoxContains(*region, pipeline::SessionReach(*session, out->report.T_map_session))) {
      // The alignment moved the session so far that it sees beyond the region read: read again
      // around the aligned pose, keep the alignment.
      where = out->report.T_map_session;
      params.T_map_session = out->report.T_map_session;
      continue;
    }
    processed = std::move(*out);
  }
  if (!processed) return PrintError(g, Status::Internal("process: the region was read twice and still did not hold the session"));
  pipeline::ProcessOutput* out = &*processed;
  auto& rep = out->report;
  const size_t ingested = prior->points_read + session->points_read;
  rep.timings.insert(rep.timings.begin(), {"ingest", ingest_s, ingested, ingest_s > 0 ? ingested / ingest_s : 0.0});
  bar.Update(0.93, "write");
  const auto tw = std::chrono::steady_clock::now();
  struct Out {
    const char* name;
    PointCloud cloud;
  };
  const std::vector<std::pair<std::string, const PointCloud*>> files = {
      {"static_prior.pcd", &out->static_prior}, {"static_session.pcd", &out->static_session}};
  for (const auto& [name, cloud] : files) {
    const Status st = io::WritePcd((fs::path(o.out) / name).string(), *cloud);
    if (!st.ok()) return PrintError(g, st);
  }
  for (const auto& [name, cloud] : {std::pair<const char*, PointCloud*>{"lifelong_map.pcd", &out->lifelong_map},
                                    {"delta_map.pcd", &out->delta_map}}) {
    const Status st = io::WritePcd((fs::path(o.out) / name).string(), XyzLabelChange(std::move(*cloud)));
    if (!st.ok()) return PrintError(g, st);
  }
  const double write_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - tw).count();
  const size_t written = rep.lifelong_points + rep.delta_points + rep.static_prior_points + rep.static_session_points;
  rep.timings.push_back({"write", write_s, written, write_s > 0 ? written / write_s : 0.0});
  rep.total_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  rep.peak_rss_bytes = pipeline::PeakRssBytes();
  json j = ReportJson(rep, params);
  j["region"] = region_doc;
  j["inputs"] = {{"prior", o.prior}, {"session", o.session},
                 {"prior_dropped_invalid", prior->dropped_invalid}, {"session_dropped_invalid", session->dropped_invalid}};
  const std::string text = j.dump(2) + "\n";
  const Status st = io::WriteFileAtomic((fs::path(o.out) / "report.json").string(), text.data(), text.size());
  if (!st.ok()) return PrintError(g, st);
  bar.Finish();
  if (g.json) {
    PrintJson(j);
    return 0;
  }
  const auto m = ToRowMajor16(rep.T_map_session);
  std::printf("aligned (%s): T_map_session\n", rep.alignment.path.c_str());
  for (int i = 0; i < 4; ++i)
    std::printf("  %12.6f %12.6f %12.6f %12.6f\n", m[4 * i], m[4 * i + 1], m[4 * i + 2], m[4 * i + 3]);
  Table t({"change class", rep.detector == "voxel" ? "prior voxels" : "prior points",
           rep.detector == "voxel" ? "session voxels" : "session points", "lifelong points", "delta points"});
  for (int k = 1; k < kNumChangeClasses; ++k)
    t.Row({ChangeClassName(static_cast<ChangeClass>(k)), std::to_string(rep.prior_voxel_counts[k]),
           std::to_string(rep.session_voxel_counts[k]), std::to_string(rep.lifelong_point_counts[k]),
           std::to_string(rep.delta_point_counts[k])});
  t.Print();
  Table ts({"stage", "seconds", "cores busy", "points/s"});
  for (const auto& s : rep.timings) {
    char a[32], b[32], c[32] = "";
    std::snprintf(a, sizeof a, "%.2f", s.seconds);
    std::snprintf(b, sizeof b, "%s", HumanCount(s.points_per_s).c_str());
    if (s.cpu_seconds >= 0 && s.seconds > 0) std::snprintf(c, sizeof c, "%.2f", s.cpu_seconds / s.seconds);
    ts.Row({s.stage, a, c, b});
  }
  ts.Print();
  std::printf("CAR %.4f, %zu clusters, lifelong %s points, delta %s points, peak RSS %s\n", rep.change_area_ratio,
              rep.clusters.size(), HumanCount(double(rep.lifelong_points)).c_str(),
              HumanCount(double(rep.delta_points)).c_str(), HumanBytes(double(rep.peak_rss_bytes)).c_str());
  std::printf("wrote %s/{lifelong_map,delta_map,static_prior,static_session}.pcd and report.json\n", o.out.c_str());
  return 0;
}

void Setup(CLI::App& app, Globals& g) {
  auto* cmd = app.add_subcommand("process", "prior + session -> lifelong map, delta map and report (offline pipeline)");
  auto o = std::make_shared<ProcessOpts>();
  cmd->add_option("--prior", o->prior, "prior: map file (PCD/PLY/LAS), session directory (its frame is the map frame) or store:NAME[@VERSION]")->required();
  cmd->add_option("--session", o->session, "session directory, session map file or store:NAME[@VERSION]")->required();
  cmd->add_option("--out", o->out, "output directory (created)")->required();
  cmd->add_option("--config", o->config, "JSON config (see below)");
  cmd->add_option("--detector", o->detector, "voxel | image (overrides change.detector)");
  cmd->add_option("--prior-time", o->prior_time,
                  "when the prior was observed (ISO-8601, e.g. 2026-01-01T00:00:00Z); a prior session directory's "
                  "started_at is used otherwise. Persistence needs the prior's age: without it every parked car "
                  "of the session stays");
  cmd->add_flag("--whole-prior", o->whole_prior,
                "process the whole prior, not only the region the session can observe (its footprint under its "
                "initial guess grown by its sensor range); the output maps then cover the whole prior");
  cmd->add_flag("--json", g.json, "print report.json on stdout, no progress bar");
  cmd->footer(kConfigHelp);
  cmd->callback([o, &g] {
    auto r = *o;
    std::vector<MapSource> keep;  // store:NAME[@VERSION] exports live until the command ends
    // The prior is resolved in RunProcessCmd, once the session says which region to read.
    ResolveOrExit(g, &r.session, "--session", &keep);
    Exit(RunProcessCmd(r, g));
  });
}

const Registration kReg("process", Setup);

}  // namespace
}  // namespace mapkeep::cli
