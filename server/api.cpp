#include "server/api.hpp"

#include <stdexcept>

namespace softarm::server {

ApiResult api_error(int status, std::string code, std::string message, Json details) {
  Json error = Json::object();
  error["code"] = std::move(code);
  error["message"] = std::move(message);
  for (auto& [key, value] : details.items()) error[key] = value;
  ApiResult result;
  result.status = status;
  result.body = Json::object();
  result.body["error"] = std::move(error);
  return result;
}

ApiResult Api::post_tune(const TuneRequest&) { return api_error(404, "not_found", "this server has no tuner"); }
ApiResult Api::get_tune() { return api_error(404, "not_found", "this server has no tuner"); }
ApiResult Api::delete_tune() { return api_error(404, "not_found", "this server has no tuner"); }

namespace {

const char* axis_name(int axis) noexcept { return axis == 0 ? "x" : axis == 1 ? "y" : "z"; }

Json vec(const control::Vec3& v) { return Json::array({v.x(), v.y(), v.z()}); }

}  // namespace

control::Path make_path(const PathRequest& request, const control::Vec3& default_center_m) {
  const control::Vec3 center = request.center_m.value_or(default_center_m);
  switch (request.kind) {
    case control::PathKind::kSine:
      return control::Path::sine(request.axis, request.amplitude_m, request.period_s, request.phase_rad, center);
    case control::PathKind::kCircle:
      return control::Path::circle(request.axis, request.axis_b, request.amplitude_m, request.period_s,
                                   request.phase_rad, center);
    case control::PathKind::kWaypoints: return control::Path::waypoints(request.points, request.interpolation);
  }
  throw std::invalid_argument("kind must be sine, circle or waypoints");
}

Json path_json(const control::Path& path) {
  Json out = Json::object();
  out["kind"] = control::to_string(path.kind());
  switch (path.kind()) {
    case control::PathKind::kSine:
      out["axis"] = axis_name(path.axis());
      out["amplitude_m"] = path.amplitude_m();
      out["period_s"] = path.period_s();
      out["phase_rad"] = path.phase_rad();
      out["center_m"] = vec(path.center_m());
      break;
    case control::PathKind::kCircle:
      out["plane"] = std::string(axis_name(path.axis_a())) + axis_name(path.axis_b());
      out["radius_m"] = path.amplitude_m();
      out["period_s"] = path.period_s();
      out["phase_rad"] = path.phase_rad();
      out["center_m"] = vec(path.center_m());
      break;
    case control::PathKind::kWaypoints: {
      Json points = Json::array();
      for (const control::Waypoint& w : path.points())
        points.push_back(Json::array({w.t_s, w.position_m.x(), w.position_m.y(), w.position_m.z()}));
      out["points"] = std::move(points);
      out["interpolation"] = control::to_string(path.interpolation());
      break;
    }
  }
  return out;
}

}  // namespace softarm::server
