#include "core/place/locate.h"

#include <chrono>

#include "core/common/voxel_hash.h"

namespace mapkeep::place {

namespace {
double Seconds(std::chrono::steady_clock::time_point a) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - a).count();
}
}  // namespace

Result<LocateResult> LocateAndVerify(const PointCloud& map, const PlaceDatabase& db,
                                     const std::vector<PointCloud>& scans_sensor,
                                     const std::vector<Eigen::Isometry3d>& T_session_scan,
                                     const LocateVerifyParams& params) {
  if (scans_sensor.size() != T_session_scan.size())
    return Status::InvalidArgument("locate: " + std::to_string(scans_sensor.size()) + " scans but " +
                                   std::to_string(T_session_scan.size()) + " poses");
  if (scans_sensor.empty()) return Status::InvalidArgument("locate: the session has no scans");
  if (db.places().empty())
    return Status::FailedPrecondition("locate: the place database of the map is empty");
  LocateResult out;
  auto t0 = std::chrono::steady_clock::now();
  const auto keyframes = BuildKeyframes(scans_sensor, T_session_scan, params.keyframes);
  out.keyframes = keyframes.size();
  if (keyframes.empty()) return Status::InvalidArgument("locate: the session yields no keyframe");
  const auto candidates = LocateSession(db, keyframes, params.locate);
  out.place_time_s = Seconds(t0);

  t0 = std::chrono::steady_clock::now();
  PointCloud session;
  for (size_t i = 0; i < scans_sensor.size(); ++i) {
    PointCloud s;
    s.points = scans_sensor[i].points;
    TransformInPlace(s, T_session_scan[i]);
    session.Append(s);
  }
  session = VoxelDownsample(session, params.session_voxel_m);
  align::AlignParams ap = params.align;
  ap.use_guess = true;
  ap.coarse_if_guess_fails = false;
  for (size_t c = 0; c < candidates.size(); ++c) {
    VerifiedCandidate v;
    v.candidate = candidates[c];
    if (out.accepted_index < 0 && static_cast<int>(c) < params.max_verified) {
      auto r = align::AlignSession(map, session, ap, candidates[c].T_map_session);
      if (!r.ok()) return r.status();
      v.tried = true;
      v.alignment = *r;
      if (r->accepted) out.accepted_index = static_cast<int>(c);
    }
    out.candidates.push_back(std::move(v));
  }
  out.verify_time_s = Seconds(t0);
  return out;
}

}  // namespace mapkeep::place
