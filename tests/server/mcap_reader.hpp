// A minimal MCAP reader for the tests (written from the spec, independent of the writer's code):
// splits a file into records, decompresses zstd chunks and reads the fields the tests check.
#pragma once

#include <zstd.h>

#include <cstdint>
#include <cstring>
#include <deque>
#include <map>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

namespace softarm::testing::mcap {

inline constexpr std::string_view kMagic{"\x89MCAP0\r\n", 8};

struct Record {
  std::uint8_t op = 0;
  std::uint64_t offset = 0;  // of the opcode, in the buffer it was read from
  std::string_view body;
};

// Reads little-endian fields in order.
class Cursor {
 public:
  explicit Cursor(std::string_view data) : data_(data) {}
  template <class T>
  T get() {
    need(sizeof(T));
    T v;
    std::memcpy(&v, data_.data() + at_, sizeof v);
    at_ += sizeof v;
    return v;
  }
  std::uint8_t u8() { return get<std::uint8_t>(); }
  std::uint16_t u16() { return get<std::uint16_t>(); }
  std::uint32_t u32() { return get<std::uint32_t>(); }
  std::uint64_t u64() { return get<std::uint64_t>(); }
  std::string_view bytes(std::size_t n) {
    need(n);
    const std::string_view s = data_.substr(at_, n);
    at_ += n;
    return s;
  }
  std::string_view string() { return bytes(u32()); }
  std::map<std::string, std::string> string_map() {
    Cursor m(bytes(u32()));
    std::map<std::string, std::string> out;
    while (!m.done()) {
      const std::string k(m.string());
      out[k] = std::string(m.string());
    }
    return out;
  }
  std::string_view rest() { return bytes(data_.size() - at_); }
  bool done() const { return at_ == data_.size(); }
  std::size_t at() const { return at_; }

 private:
  void need(std::size_t n) const {
    if (data_.size() - at_ < n) throw std::runtime_error("MCAP: truncated");
  }
  std::string_view data_;
  std::size_t at_ = 0;
};

// The records of `data` from `from` on (to the end, or to the first `stop` opcode included).
inline std::vector<Record> records(std::string_view data, std::size_t from = 0, std::uint8_t stop = 0) {
  std::vector<Record> out;
  Cursor c(data.substr(from));
  while (!c.done()) {
    const std::uint64_t at = from + c.at();
    const std::uint8_t op = c.u8();
    const std::uint64_t length = c.u64();
    out.push_back({op, at, c.bytes(length)});
    if (op == stop) break;
  }
  return out;
}

inline std::string decompress(std::string_view compressed, std::uint64_t size) {
  std::string out(size, '\0');
  const std::size_t n = ZSTD_decompress(out.data(), out.size(), compressed.data(), compressed.size());
  if (ZSTD_isError(n) || n != size) throw std::runtime_error("MCAP: bad zstd chunk");
  return out;
}

struct Chunk {
  std::uint64_t start_ns, end_ns, uncompressed_size;
  std::uint32_t crc;
  std::string compression;
  std::string records;  // decompressed
};
inline Chunk read_chunk(std::string_view body) {
  Cursor c(body);
  Chunk k;
  k.start_ns = c.u64();
  k.end_ns = c.u64();
  k.uncompressed_size = c.u64();
  k.crc = c.u32();
  k.compression = std::string(c.string());
  const std::string_view data = c.bytes(c.u64());
  k.records = k.compression == "zstd" ? decompress(data, k.uncompressed_size) : std::string(data);
  return k;
}

struct Message {
  std::uint16_t channel_id;
  std::uint32_t sequence;
  std::uint64_t log_ns, publish_ns;
  std::string_view data;
};
inline Message read_message(std::string_view body) {
  Cursor c(body);
  Message m;
  m.channel_id = c.u16();
  m.sequence = c.u32();
  m.log_ns = c.u64();
  m.publish_ns = c.u64();
  m.data = c.rest();
  return m;
}

struct Footer {
  std::uint64_t summary_start, summary_offset_start;
  std::uint32_t summary_crc;
};
// The footer of a whole file (checks both magics).
inline Footer read_footer(std::string_view file) {
  if (file.size() < 2 * kMagic.size() + 29 || file.substr(0, 8) != kMagic || file.substr(file.size() - 8) != kMagic)
    throw std::runtime_error("MCAP: no magic");
  Cursor c(file.substr(file.size() - 8 - 29, 29));
  if (c.u8() != 0x02 || c.u64() != 20) throw std::runtime_error("MCAP: no footer");
  return {c.u64(), c.u64(), c.u32()};
}

// Every message of a file, read front to back through its chunks, with the channels' topics.
struct Contents {
  std::map<std::uint16_t, std::string> topics;             // channel id -> topic
  std::map<std::uint16_t, std::string> schema_of_channel;  // channel id -> schema name
  std::vector<Message> messages;                           // data views into `chunks`
  std::deque<std::string> chunks;  // decompressed, kept for the views (a deque never moves them)
};
inline Contents read_all(std::string_view file) {
  Contents out;
  std::map<std::uint16_t, std::string> schemas;
  for (const Record& r : records(file, 8, 0x0F)) {
    if (r.op != 0x06) continue;
    out.chunks.push_back(read_chunk(r.body).records);
    for (const Record& inner : records(out.chunks.back())) {
      Cursor c(inner.body);
      if (inner.op == 0x03) {
        const std::uint16_t id = c.u16();
        schemas[id] = std::string(c.string());
      } else if (inner.op == 0x04) {
        const std::uint16_t id = c.u16();
        const std::uint16_t schema = c.u16();
        out.topics[id] = std::string(c.string());
        out.schema_of_channel[id] = schemas.at(schema);
      } else if (inner.op == 0x05) {
        out.messages.push_back(read_message(inner.body));
      }
    }
  }
  return out;
}

}  // namespace softarm::testing::mcap
