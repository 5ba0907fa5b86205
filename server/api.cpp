#include "server/api.hpp"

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

}  // namespace softarm::server
