#include "server/http_util.hpp"

#include <cctype>
#include <system_error>

namespace softarm::server::http_util {

std::string dump(const Json& json) { return json.dump(-1, ' ', false, Json::error_handler_t::replace); }

char lower_char(char c) { return static_cast<char>(std::tolower(static_cast<unsigned char>(c))); }

std::string lower(std::string_view text) {
  std::string out(text);
  for (char& c : out) c = lower_char(c);
  return out;
}

bool iequals(std::string_view a, std::string_view b) {
  if (a.size() != b.size()) return false;
  for (std::size_t i = 0; i < a.size(); ++i)
    if (lower_char(a[i]) != lower_char(b[i])) return false;
  return true;
}

std::string_view trim(std::string_view text) {
  while (!text.empty() && (text.front() == ' ' || text.front() == '\t')) text.remove_prefix(1);
  while (!text.empty() && (text.back() == ' ' || text.back() == '\t')) text.remove_suffix(1);
  return text;
}

namespace {

int hex_value(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

}  // namespace

bool percent_decode(std::string_view in, std::string& out, bool plus_as_space) {
  out.clear();
  out.reserve(in.size());
  for (std::size_t i = 0; i < in.size(); ++i) {
    const char c = in[i];
    if (c == '%') {
      if (i + 2 >= in.size()) return false;
      const int hi = hex_value(in[i + 1]);
      const int lo = hex_value(in[i + 2]);
      if (hi < 0 || lo < 0) return false;
      out += static_cast<char>(hi * 16 + lo);
      i += 2;
    } else if (c == '+' && plus_as_space) {
      out += ' ';
    } else {
      out += c;
    }
  }
  return true;
}

std::map<std::string, std::string> parse_query(std::string_view query) {
  std::map<std::string, std::string> out;
  std::size_t count = 0;
  while (!query.empty() && count < kMaxQueryParams) {
    const std::size_t amp = query.find('&');
    const std::string_view pair = query.substr(0, amp);
    query = amp == std::string_view::npos ? std::string_view{} : query.substr(amp + 1);
    if (pair.empty()) continue;
    ++count;
    const std::size_t eq = pair.find('=');
    std::string key;
    std::string value;
    if (!percent_decode(pair.substr(0, eq), key, true)) continue;
    if (eq != std::string_view::npos && !percent_decode(pair.substr(eq + 1), value, true)) continue;
    out.emplace(std::move(key), std::move(value));
  }
  return out;
}

std::pair<std::string, std::string> split_target(std::string_view target) {
  const std::size_t q = target.find('?');
  if (q == std::string_view::npos) return {std::string(target), std::string()};
  return {std::string(target.substr(0, q)), std::string(target.substr(q + 1))};
}

std::optional<std::string> safe_relative_path(std::string_view raw_path) {
  std::string decoded;
  if (!percent_decode(raw_path, decoded, false)) return std::nullopt;
  if (decoded.empty() || decoded.front() != '/' || decoded.size() > 1024) return std::nullopt;
  std::string relative;
  bool directory = false;
  std::size_t pos = 1;
  while (pos <= decoded.size()) {
    std::size_t end = decoded.find('/', pos);
    if (end == std::string::npos) end = decoded.size();
    const std::string_view segment(decoded.data() + pos, end - pos);
    if (segment.empty()) {
      if (end != decoded.size()) return std::nullopt;
      directory = true;
      break;
    }
    if (segment.front() == '.') return std::nullopt;
    for (const char c : segment) {
      const auto byte = static_cast<unsigned char>(c);
      if (byte < 0x20 || byte == 0x7F || c == '\\' || c == ':') return std::nullopt;
    }
    if (!relative.empty()) relative += '/';
    relative += segment;
    pos = end + 1;
  }
  if (relative.empty() || directory) relative += relative.empty() ? "index.html" : "/index.html";
  return relative;
}

std::optional<std::filesystem::path> resolve_in_root(const std::filesystem::path& root, const std::string& relative) {
  std::error_code ec;
  const std::filesystem::path canonical_root = std::filesystem::canonical(root, ec);
  if (ec) return std::nullopt;
  std::filesystem::path file = std::filesystem::canonical(canonical_root / relative, ec);
  if (ec) return std::nullopt;
  if (std::filesystem::is_directory(file, ec)) {
    file = std::filesystem::canonical(file / "index.html", ec);
    if (ec) return std::nullopt;
  }
  // Component by component: "/web-other" is not inside "/web".
  auto r = canonical_root.begin();
  auto f = file.begin();
  for (; r != canonical_root.end(); ++r, ++f)
    if (f == file.end() || *r != *f) return std::nullopt;
  if (f == file.end() || !std::filesystem::is_regular_file(file, ec)) return std::nullopt;
  return file;
}

std::string_view mime_type(std::string_view path) {
  const std::size_t dot = path.rfind('.');
  const std::string ext = dot == std::string_view::npos ? std::string() : lower(path.substr(dot + 1));
  static const std::pair<std::string_view, std::string_view> kTypes[] = {
      {"html", "text/html; charset=utf-8"},
      {"htm", "text/html; charset=utf-8"},
      {"css", "text/css; charset=utf-8"},
      {"js", "text/javascript; charset=utf-8"},
      {"mjs", "text/javascript; charset=utf-8"},
      {"json", "application/json"},
      {"map", "application/json"},
      {"txt", "text/plain; charset=utf-8"},
      {"csv", "text/csv; charset=utf-8"},
      {"svg", "image/svg+xml"},
      {"png", "image/png"},
      {"jpg", "image/jpeg"},
      {"jpeg", "image/jpeg"},
      {"gif", "image/gif"},
      {"ico", "image/x-icon"},
      {"webp", "image/webp"},
      {"wasm", "application/wasm"},
      {"woff", "font/woff"},
      {"woff2", "font/woff2"},
      {"ttf", "font/ttf"},
  };
  for (const auto& [extension, type] : kTypes)
    if (ext == extension) return type;
  return "application/octet-stream";
}

bool is_json_content_type(std::string_view value) {
  const std::size_t semicolon = value.find(';');
  return iequals(trim(value.substr(0, semicolon)), "application/json");
}

bool constant_time_equals(std::string_view given, std::string_view expected) {
  unsigned diff = given.size() != expected.size() ? 1u : 0u;
  for (std::size_t i = 0; i < expected.size(); ++i) {
    const auto want = static_cast<unsigned char>(expected[i]);
    const auto got = static_cast<unsigned char>(i < given.size() ? given[i] : 0);
    diff |= want ^ got;
  }
  return diff == 0;
}

std::optional<std::string> host_of(std::string_view header) {
  header = trim(header);
  std::string_view host;
  std::string_view port;
  if (header.starts_with('[')) {
    const std::size_t close = header.find(']');
    if (close == std::string_view::npos) return std::nullopt;
    host = header.substr(1, close - 1);
    const std::string_view rest = header.substr(close + 1);
    if (!rest.empty()) {
      if (rest.front() != ':') return std::nullopt;
      port = rest.substr(1);
      if (port.empty()) return std::nullopt;
    }
    for (const char c : host)
      if (!std::isxdigit(static_cast<unsigned char>(c)) && c != ':' && c != '.') return std::nullopt;
  } else {
    const std::size_t colon = header.find(':');
    host = header.substr(0, colon);
    if (colon != std::string_view::npos) {
      port = header.substr(colon + 1);
      if (port.empty()) return std::nullopt;
    }
    if (host.ends_with('.')) host.remove_suffix(1);  // "localhost." is the same name
    for (const char c : host)
      if (!std::isalnum(static_cast<unsigned char>(c)) && c != '.' && c != '-' && c != '_') return std::nullopt;
  }
  if (host.empty() || port.size() > 5) return std::nullopt;
  for (const char c : port)
    if (c < '0' || c > '9') return std::nullopt;
  return lower(host);
}

}  // namespace softarm::server::http_util
