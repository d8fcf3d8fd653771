// /api/v1/sessions: create, list, status, delete, process, jobs.
#include <nlohmann/json.hpp>

#include "server/daemon/api_error.h"
#include "server/daemon/routes.h"
#include "server/daemon/upload.h"

namespace limner::daemon {
namespace {

nlohmann::json ParseBody(const std::string& body) {
  if (body.find_first_not_of(" \t\r\n") == std::string::npos) return nlohmann::json::object();
  try {
    nlohmann::json j = nlohmann::json::parse(body);
    if (!j.is_object()) throw ApiError(400, "bad_json", "request body must be a JSON object");
    return j;
  } catch (const nlohmann::json::parse_error& e) {
    throw ApiError(400, "bad_json",
                   "request body is not valid JSON (byte " + std::to_string(e.byte) + ")");
  }
}

}  // namespace

std::string Param(const httplib::Request& req, const char* name) {
  return req.has_param(name) ? req.get_param_value(name) : std::string();
}

void AddSessionRoutes(Router& router, DaemonContext& ctx) {
  router.Add(
      "POST", "/api/v1/sessions",
      [&ctx](const httplib::Request& req, httplib::Response& res,
             const httplib::ContentReader* reader) {
        const nlohmann::json body = ParseBody(ReceiveToString(req, *reader, ctx.max_json_bytes));
        std::string name = "session";
        if (body.contains("name")) {
          if (!body["name"].is_string() || body["name"].get<std::string>().empty() ||
              body["name"].get<std::string>().size() > 200)
            throw ApiError(400, "bad_field", "field 'name' must be a string of 1-200 characters");
          name = body["name"].get<std::string>();
        }
        const std::string session = ctx.store->CreateSession(name);
        res.set_header("Location", "/api/v1/sessions/" +
                                       nlohmann::json::parse(session)["id"].get<std::string>());
        SendJson(res, 201, session);
      });
  router.Add(
      "GET", "/api/v1/sessions",
      [&ctx](const httplib::Request&, httplib::Response& res, const httplib::ContentReader*) {
        SendJson(res, 200, ctx.store->ListSessionsJson());
      });
  router.Add(
      "GET", "/api/v1/sessions/{sid}",
      [&ctx](const httplib::Request& req, httplib::Response& res, const httplib::ContentReader*) {
        SendJson(res, 200, ctx.store->SessionJson(req.matches[1]));
      });
  router.Add(
      "DELETE", "/api/v1/sessions/{sid}",
      [&ctx](const httplib::Request& req, httplib::Response& res, const httplib::ContentReader*) {
        ctx.store->DeleteSession(req.matches[1]);
        SendJson(res, 200, nlohmann::json{{"id", req.matches[1]}, {"deleted", true}}.dump());
      });
  router.Add("POST", "/api/v1/sessions/{sid}/process",
             [&ctx](const httplib::Request& req, httplib::Response& res,
                    const httplib::ContentReader* reader) {
               const nlohmann::json body =
                   ParseBody(ReceiveToString(req, *reader, ctx.max_json_bytes));
               bool refine = true;
               std::string merge = "reliability";
               if (body.contains("refine")) {
                 if (!body["refine"].is_boolean())
                   throw ApiError(400, "bad_field", "field 'refine' must be true or false");
                 refine = body["refine"].get<bool>();
               }
               if (body.contains("merge")) {
                 if (!body["merge"].is_string())
                   throw ApiError(400, "bad_field",
                                  "field 'merge' must be \"reliability\", \"first\" or \"mean\"");
                 merge = body["merge"].get<std::string>();
                 if (merge != "reliability" && merge != "first" && merge != "mean")
                   throw ApiError(
                       400, "bad_field",
                       "field 'merge': unknown mode '" + merge + "' (reliability, first or mean)");
               }
               SendJson(res, 202, ctx.store->StartProcessing(req.matches[1], refine, merge));
             });
  router.Add(
      "GET", "/api/v1/sessions/{sid}/jobs",
      [&ctx](const httplib::Request& req, httplib::Response& res, const httplib::ContentReader*) {
        SendJson(res, 200, ctx.store->JobsJson(req.matches[1]));
      });
}

}  // namespace limner::daemon
