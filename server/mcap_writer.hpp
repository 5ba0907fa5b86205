// A streaming MCAP writer (https://mcap.dev/spec, format version 0): Magic, Header, the data
// section as zstd-compressed Chunk records each followed by its MessageIndex records, DataEnd
// with the data section's CRC, a summary section (Schema, Channel, Metadata index, Statistics,
// ChunkIndex), SummaryOffset records, Footer, Magic. Every CRC the format has is filled in.
//
// Streamed: finished bytes go to the sink a chunk at a time (the header, each compressed chunk
// with its indexes, the summary); the writer holds one chunk being filled, at most one being
// compressed, and the index (a MessageIndex per channel of the current chunk, a ChunkIndex per
// chunk), never the file. With `threaded`, a helper thread compresses, checksums and hands the
// previous chunk to the sink while the caller fills the next; the sink is then called from that
// thread, one call at a time, never concurrently with another call of it.
//
// Schemas and channels are written into the data section (inside the chunk) before their first
// message, and again in the summary. Not thread-safe: one thread writes.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

namespace softarm::server {

struct McapWriterOptions {
  std::string library;                 // the Header's library field
  std::string profile;                 // the Header's profile ("" for none)
  int zstd_level = 1;                  // ZSTD_c_compressionLevel (negative: zstd's fast levels)
  std::size_t chunk_bytes = 1u << 20;  // a chunk is closed once its records reach this size
  bool threaded = true;                // compress on a helper thread
  bool chunk_crc = true;               // the chunks' uncompressed_crc (0 means "not checked")
};

// CRC-32 (ISO-HDLC, zlib's) continued from `crc` over `data`.
std::uint32_t mcap_crc32(std::uint32_t crc, std::string_view data) noexcept;

class McapWriter {
 public:
  // The sink takes the file's bytes in order; false stops the writer (every later call fails
  // fast and writes nothing more).
  using Sink = std::function<bool(std::string_view bytes)>;

  McapWriter(Sink sink, McapWriterOptions options);
  McapWriter(const McapWriter&) = delete;
  McapWriter& operator=(const McapWriter&) = delete;
  ~McapWriter();  // without finish(), stops the helper and writes nothing more

  // Ids from 1, in the order added; nothing is written until a message uses them.
  std::uint16_t add_schema(std::string_view name, std::string_view encoding, std::string_view data);
  std::uint16_t add_channel(std::uint16_t schema_id, std::string_view topic, std::string_view message_encoding,
                            const std::map<std::string, std::string>& metadata = {});
  // A Metadata record in the data section (outside chunks; closes the current chunk) and its
  // MetadataIndex in the summary.
  bool add_metadata(std::string_view name, const std::map<std::string, std::string>& metadata);

  // A message whose data the caller appends to the returned string (the chunk being filled,
  // so no copy is made) before end_message(); nothing else may be written in between.
  std::string& begin_message(std::uint16_t channel_id, std::uint32_t sequence, std::uint64_t log_time_ns,
                             std::uint64_t publish_time_ns);
  // Closes the message; false once the sink has refused bytes.
  bool end_message();
  bool write_message(std::uint16_t channel_id, std::uint32_t sequence, std::uint64_t log_time_ns,
                     std::uint64_t publish_time_ns, std::string_view data);

  // Writes the last chunk, DataEnd, the summary and the footer; true if the sink took it all.
  // Throws what the helper thread threw (e.g. a zstd error). Nothing may be written after.
  bool finish();

  bool ok() const noexcept;  // the sink has taken everything so far
  std::uint64_t message_count() const noexcept;
  std::uint64_t bytes_written() const noexcept;  // handed to the sink (after finish: the file size)

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace softarm::server
