// libFuzzer target: the CDR decoders (PointCloud2, Odometry, PoseStamped, TFMessage). The first
// byte picks the message type, the rest is the serialized message.
#include <cstdint>

#include "core/io/cdr.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  namespace ros = mapkeep::io::ros;
  const uint8_t* m = data + 1;
  const size_t n = size - 1;
  switch (data[0] % 4) {
    case 0: {
      auto c = ros::DecodePointCloud2(m, n, "cloud");
      if (c.ok() &&
          (!c->cloud.Validate().empty() || (!c->ring.empty() && c->ring.size() != c->cloud.size())))
        __builtin_trap();
      break;
    }
    case 1:
      (void)ros::DecodeOdometry(m, n, "odom");
      break;
    case 2:
      (void)ros::DecodePoseStamped(m, n, "pose");
      break;
    default: {
      auto tf = ros::DecodeTfMessage(m, n, "tf");
      if (tf.ok())
        for (const auto& t : *tf)
          if (!t.T_parent_child.matrix().allFinite()) __builtin_trap();
      break;
    }
  }
  return 0;
}
