#pragma once
// Region-scoped jobs (issue 22): the part of a map a session can change, and the persistence
// history of that part only.
//
// A job reads only the map tiles its region touches (storage::MapStore::ReadRegion), runs every
// stage on them and commits only them (CommitRegion). The region is the session's footprint in
// the map frame (under its initial guess or located pose) grown by a margin derived from the
// session itself (SessionRegion). The persistence history, one attachment for the whole map, is
// filtered to the region's cells straight from its serialised bytes (HistoryInRegion: cells
// outside are skipped, never materialised), and the session's new evidence is appended to the
// newest whole history at commit time (AppendHistoryEvidence), so two jobs on disjoint regions
// both keep their evidence.
//
// Frames: boxes are map-frame x-y, metres. Thread safety: pure functions.

#include <cstdint>
#include <span>
#include <vector>

#include <Eigen/Geometry>

#include "core/common/cloud.h"
#include "core/common/status.h"
#include "core/common/transform.h"
#include "core/persistence/history.h"
#include "core/pipeline/process.h"

namespace mapkeep::pipeline {

/// The session's sensor range: its longest return, measured from each point's scan origin
/// (T_frame_scan[scan_index].translation()). 0 for a single map (no scans).
float SessionSensorRangeM(const MapInput& session);

/// The map-frame x-y box a job on `session` placed at `T_map_session` must read.
///
/// The footprint is the session's bounding box under T_map_session (its 8 corners
/// transformed, the box AlignStage crops the prior to). The margin is the session's sensor
/// range (SessionSensorRangeM): every ray of the session, returns and the no-return rays the
/// change detector casts (capped at 0.95 x the scan's longest return, core/change/observation.h)
/// ends within that distance of a scan origin, and the origins lie inside the footprint, so
/// nothing beyond footprint + range is observed and nothing there can change; the margin also
/// absorbs the alignment's correction of the guess (metres, far less than a sensor range). The
/// margin is at least `min_margin_m` — callers pass ProcessParams::align_prior_crop_margin_m so
/// that the alignment sees the same prior as without regions (a single map has no range).
Eigen::AlignedBox2d SessionRegion(const MapInput& session, const Isometry3d& T_map_session, float min_margin_m);

/// What the session at `T_map_session` can observe, x-y: its points' box and every scan origin
/// grown by the sensor range (the tight version of SessionRegion, without the extra margin). A
/// job checks that the aligned session's reach lies inside the region it read.
Eigen::AlignedBox2d SessionReach(const MapInput& session, const Isometry3d& T_map_session);

/// Place recognition of a session without any guess against `map` with its database `db`
/// (what AlignStage does first; the daemon runs it on its own so that the job then reads only
/// the region around the located pose). summary.accepted tells whether it located the session.
LocateSummary LocateInMap(const PointCloud& map, const place::PlaceDatabase& db, const MapInput& session,
                          const ProcessParams& params);

/// True when `inner` lies inside `outer` (e.g. the aligned session's region inside the region
/// that was read).
bool BoxContains(const Eigen::AlignedBox2d& outer, const Eigen::AlignedBox2d& inner);

/// The points of `cloud` inside `box` (x-y, inclusive), all fields kept.
PointCloud CropToRegion(const PointCloud& cloud, const Eigen::AlignedBox2d& box);

/// The cells of a serialised PersistenceHistory (history.h's format) whose square overlaps
/// `box`, as a PersistenceHistory; cells outside are skipped without being decoded. Corruption
/// for malformed bytes (checksum, truncation), as PersistenceHistory::Deserialize.
Result<persistence::PersistenceHistory> HistoryInRegion(std::span<const uint8_t> bytes,
                                                        const Eigen::AlignedBox2d& box);

/// `base` (serialised; empty = no history yet) with the evidence `after` holds beyond `before`
/// appended cell by cell, serialised. `after` must be `before` updated by this session
/// (persistence::UpdateHistory only appends entries to cells), so the difference is exactly the
/// session's evidence; `base` is the newest whole history when the job commits, which may hold
/// other jobs' evidence since `before` was read. InvalidArgument when the cell sizes differ or
/// `after` lacks entries of `before`.
Result<std::vector<uint8_t>> AppendHistoryEvidence(std::span<const uint8_t> base,
                                                   const persistence::PersistenceHistory& before,
                                                   const persistence::PersistenceHistory& after);

}  // namespace mapkeep::pipeline
