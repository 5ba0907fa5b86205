// The channels softarm publishes to Foxglove (issue 12): live on the foxglove.websocket.v1
// endpoint /foxglove (server/foxglove_session.*) and in a trial's MCAP file (server/mcap_*).
// Both use these topics, schemas and encoders, so a recording and a live connection look the same
// to a viewer.
//
// Every message is JSON (message encoding "json", schema encoding "jsonschema"). The schemas of
// tip, target, scene and events are Foxglove's own (@foxglove/schemas: foxglove.PoseInFrame,
// foxglove.SceneUpdate, foxglove.Log), written out for the fields softarm sends; the state has a
// schema of ours (softarm.State), the state message of SPEC §5 without its "type".
//
// Times: a message's timestamp (and its MCAP log time) is the plant time t_s of its sample in
// nanoseconds. The frame of every pose and entity is "base" (SPEC §2: +y along the unbent arm,
// +z up), in metres.
//
// The encoders append to `out` and never clear it; they allocate only when `out` must grow, so a
// string reused across messages stops allocating once it has room.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "control/kinematics.hpp"
#include "control/params.hpp"
#include "control/types.hpp"

namespace softarm::server::foxglove {

inline constexpr std::string_view kStateTopic = "/softarm/state";
inline constexpr std::string_view kTipTopic = "/softarm/tip";
inline constexpr std::string_view kTargetTopic = "/softarm/target";
inline constexpr std::string_view kSceneTopic = "/softarm/scene";
inline constexpr std::string_view kEventsTopic = "/softarm/events";
// Advertised by clients (clientPublish): targets, as POST /api/target takes them.
inline constexpr std::string_view kCmdTargetTopic = "/softarm/cmd/target";

inline constexpr std::string_view kFrameId = "base";
inline constexpr std::string_view kMessageEncoding = "json";
inline constexpr std::string_view kSchemaEncoding = "jsonschema";

struct Channel {
  std::string_view topic;
  std::string_view schema_name;
  std::string_view schema;  // JSON Schema text
};

// The five published channels, in this order: state, tip, target, scene, events.
enum ChannelIndex : int { kState = 0, kTip, kTarget, kScene, kEvents, kChannelCount };
const std::array<Channel, kChannelCount>& channels();

// Plant seconds to nanoseconds (negative and non-finite times to 0).
std::uint64_t to_ns(double t_s) noexcept;

// /softarm/state from a logged sample: seq, t_s, trial_id (null when < 0), mode, estimator,
// tip_m, target_m, segments (theta_rad, phi_rad, theta_hat_rad, phi_hat_rad, u, delta_hat,
// pressure_kpa), true_tip_m (null without one): the fields of the CSV row, non-finite numbers as
// null. The live channel sends App::state_json (the /ws state message: these and more).
void append_state(const control::Sample& s, std::int64_t trial_id, std::string& out);

// foxglove.PoseInFrame at p in the base frame, identity orientation.
void append_pose(const control::Vec3& p_m, std::uint64_t stamp_ns, std::string& out);

// What the scene draws, sized to the arm (markers scale with its length).
struct SceneStyle {
  double marker_m = 0.01;  // diameter of the tip and target spheres
  double line_m = 0.004;   // backbone thickness
  double point_m = 0.003;  // diameter of a workspace point
};
SceneStyle scene_style(const control::ChainModel& chain);

// foxglove.SceneUpdate with one entity "arm": each FMA's backbone as a line strip (the model's
// links at the sample's measured theta and phi), the measured tip and the target as spheres.
void append_arm_scene(const control::ChainModel& chain, const control::Sample& s, std::uint64_t stamp_ns,
                      std::string& out);
// foxglove.SceneUpdate with one entity "workspace": the reachable workspace as small spheres,
// every n-th of points_m so that at most kWorkspaceScenePoints are sent (fma-2's 5832 points of
// control::workspace_samples as spheres are one 1.3 MB message, more than a slow link takes within
// the stall timeout; 1000 are 0.2 MB). Live and MCAP pass the same samples and get the same scene.
inline constexpr std::size_t kWorkspaceScenePoints = 1000;
void append_workspace_scene(const control::ChainModel& chain, const std::vector<control::Vec3>& points_m,
                            std::uint64_t stamp_ns, std::string& out);

// foxglove.Log levels.
enum class LogLevel : int { kUnknown = 0, kDebug = 1, kInfo = 2, kWarning = 3, kError = 4, kFatal = 5 };
// The level an event of kind `event` (the "event" field of SPEC's event messages: trial, estop,
// fault, safety, storage, gains, estimator, ...) is logged at; `status` is its "status" or
// "state" field where it has one ("failed", "error", "low", ...).
LogLevel event_level(std::string_view event, std::string_view status = {});
// foxglove.Log, name "softarm", no file or line.
void append_log(LogLevel level, std::string_view message, std::uint64_t stamp_ns, std::string& out);

// foxglove.Log of one softarm event: `kind` is its "event" (a DB event's kind), `payload_json`
// its JSON object (the live event message, or the DB event's payload; "type" and "event" are
// left out of the text). The message reads "trial: trial_id=3 status=failed reason=...", the
// level is event_level's of its "status" (or "state").
void append_event_log(std::string_view kind, std::string_view payload_json, std::uint64_t stamp_ns, std::string& out);

// JSON text helpers the encoders use (exposed for the session and the tests).
void append_json_number(double v, std::string& out);              // shortest round-trip form; null if not finite
void append_json_string(std::string_view s, std::string& out);    // quoted, escaped
void append_json_time(std::uint64_t stamp_ns, std::string& out);  // {"sec":..,"nsec":..}

}  // namespace softarm::server::foxglove
