// Pure helpers of the HTTP transport (server/http_*.cpp): strings, percent-decoding, queries,
// static file paths, MIME types, Host headers, constant-time comparison. No sockets, no state.
#pragma once

#include <cstddef>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <utility>

#include "server/api.hpp"

namespace softarm::server::http_util {

inline constexpr std::size_t kMaxQueryParams = 32;

// Compact JSON; invalid UTF-8 is replaced rather than thrown on.
std::string dump(const Json& json);

char lower_char(char c);
std::string lower(std::string_view text);
bool iequals(std::string_view a, std::string_view b);
std::string_view trim(std::string_view text);  // spaces and tabs

// false on a malformed escape.
bool percent_decode(std::string_view in, std::string& out, bool plus_as_space);
// "a=1&b=%20x": decoded pairs, at most kMaxQueryParams; the first of repeated keys wins; pairs
// with malformed escapes are skipped.
std::map<std::string, std::string> parse_query(std::string_view query);
// "/p?q" -> {"/p", "q"}.
std::pair<std::string, std::string> split_target(std::string_view target);

// The file a static request may read, relative to the web root, or nullopt for anything that
// could leave it or is not plainly a file name: malformed escapes, NUL and control characters,
// backslashes, colons, empty segments ("//etc/passwd"), and any segment starting with '.' (".",
// "..", hidden files), all checked after percent-decoding ("%2e%2e%2f"). Decoding happens once,
// so "%252e" stays the literal name "%2e". A trailing '/' means its index.html.
std::optional<std::string> safe_relative_path(std::string_view raw_path);
// root / relative (its index.html for a directory) resolved through every symlink, if that is a
// regular file inside the canonical root: a symlink in the web root that points out of it is
// refused like a missing file.
std::optional<std::filesystem::path> resolve_in_root(const std::filesystem::path& root, const std::string& relative);

std::string_view mime_type(std::string_view path);
bool is_json_content_type(std::string_view value);

// Compares every byte of expected whatever the input, so the time taken does not tell how much
// of a guess was right (tokens, lease keys).
bool constant_time_equals(std::string_view given, std::string_view expected);

// The host part of a Host header, lower case, without port, brackets or a trailing dot:
// "LocalHost:8080" -> "localhost", "[::1]:80" -> "::1". nullopt if malformed.
std::optional<std::string> host_of(std::string_view header);

}  // namespace softarm::server::http_util
