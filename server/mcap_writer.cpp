#include "server/mcap_writer.hpp"

#include <zlib.h>
#include <zstd.h>

#include <atomic>
#include <bit>
#include <condition_variable>
#include <cstring>
#include <exception>
#include <mutex>
#include <stdexcept>
#include <thread>
#include <utility>

namespace softarm::server {
namespace {

static_assert(std::endian::native == std::endian::little, "MCAP integers are little-endian; so is this code");

constexpr std::string_view kMagic{"\x89MCAP0\r\n", 8};
constexpr std::string_view kCompression = "zstd";

enum Op : std::uint8_t {
  kHeader = 0x01,
  kFooter = 0x02,
  kSchema = 0x03,
  kChannel = 0x04,
  kMessage = 0x05,
  kChunk = 0x06,
  kMessageIndex = 0x07,
  kChunkIndex = 0x08,
  kStatistics = 0x0B,
  kMetadata = 0x0C,
  kMetadataIndex = 0x0D,
  kSummaryOffset = 0x0E,
  kDataEnd = 0x0F,
};

template <class T>
void put(std::string& out, T v) {
  char bytes[sizeof(T)];
  std::memcpy(bytes, &v, sizeof(T));
  out.append(bytes, sizeof(T));
}
void put_u8(std::string& out, std::uint8_t v) { out.push_back(static_cast<char>(v)); }
void put_u16(std::string& out, std::uint16_t v) { put(out, v); }
void put_u32(std::string& out, std::uint32_t v) { put(out, v); }
void put_u64(std::string& out, std::uint64_t v) { put(out, v); }
void put_string(std::string& out, std::string_view s) {
  put_u32(out, static_cast<std::uint32_t>(s.size()));
  out.append(s);
}
void put_string_map(std::string& out, const std::map<std::string, std::string>& map) {
  std::uint32_t bytes = 0;
  for (const auto& [k, v] : map) bytes += static_cast<std::uint32_t>(8 + k.size() + v.size());
  put_u32(out, bytes);
  for (const auto& [k, v] : map) {
    put_string(out, k);
    put_string(out, v);
  }
}
void patch_u64(std::string& out, std::size_t at, std::uint64_t v) { std::memcpy(out.data() + at, &v, sizeof v); }

// Starts a record: opcode and a length patched by end_record.
std::size_t begin_record(std::string& out, std::uint8_t op) {
  put_u8(out, op);
  const std::size_t at = out.size();
  put_u64(out, 0);
  return at;
}
void end_record(std::string& out, std::size_t length_at) { patch_u64(out, length_at, out.size() - length_at - 8); }

struct Schema {
  std::string name, encoding, data;
  bool in_data = false;  // written into the data section
};
struct ChannelInfo {
  std::uint16_t schema_id = 0;
  std::string topic, message_encoding;
  std::map<std::string, std::string> metadata;
  bool in_data = false;
};

// The records of the chunk being filled and their index.
struct Chunk {
  std::string records;
  std::vector<std::vector<std::pair<std::uint64_t, std::uint64_t>>> index;  // [channel id - 1]: (log time, offset)
  std::uint64_t start_ns = 0, end_ns = 0;
  bool has_messages = false;

  void clear() {
    records.clear();
    for (auto& i : index) i.clear();
    start_ns = end_ns = 0;
    has_messages = false;
  }
};

struct ChunkIndex {
  std::uint64_t start_ns, end_ns, offset, length;
  std::vector<std::pair<std::uint16_t, std::uint64_t>> message_index_offsets;
  std::uint64_t message_index_length, compressed_size, uncompressed_size;
};

struct MetadataIndex {
  std::uint64_t offset, length;
  std::string name;
};

void put_schema(std::string& out, std::uint16_t id, const Schema& s) {
  const std::size_t at = begin_record(out, kSchema);
  put_u16(out, id);
  put_string(out, s.name);
  put_string(out, s.encoding);
  put_string(out, s.data);
  end_record(out, at);
}
void put_channel(std::string& out, std::uint16_t id, const ChannelInfo& c) {
  const std::size_t at = begin_record(out, kChannel);
  put_u16(out, id);
  put_u16(out, c.schema_id);
  put_string(out, c.topic);
  put_string(out, c.message_encoding);
  put_string_map(out, c.metadata);
  end_record(out, at);
}

}  // namespace

std::uint32_t mcap_crc32(std::uint32_t crc, std::string_view data) noexcept {
  return static_cast<std::uint32_t>(
      crc32_z(crc, reinterpret_cast<const Bytef*>(data.data()), static_cast<z_size_t>(data.size())));
}

struct McapWriter::Impl {
  Sink sink;
  McapWriterOptions options;
  std::vector<Schema> schemas;
  std::vector<ChannelInfo> channels;

  // Caller side.
  std::unique_ptr<Chunk> filling = std::make_unique<Chunk>();
  std::size_t message_at = 0;
  std::uint16_t message_channel = 0;
  std::uint64_t message_log_ns = 0;
  std::uint64_t messages = 0;
  std::vector<std::uint64_t> channel_counts;  // [channel id - 1]
  std::uint64_t start_ns = 0, end_ns = 0;
  std::uint32_t metadata_count = 0;
  bool finished = false;

  // Output side: the helper thread's while it runs a chunk, the caller's otherwise.
  ZSTD_CCtx* zstd = nullptr;
  std::string compressed, out;
  std::uint64_t offset = 0;
  std::uint32_t data_crc = 0;
  std::vector<ChunkIndex> chunk_indexes;
  std::vector<MetadataIndex> metadata_indexes;
  std::atomic<bool> ok{true};
  std::atomic<std::uint64_t> written{0};

  // Hand-off to the helper: one chunk at a time.
  std::mutex mutex;
  std::condition_variable changed;
  std::unique_ptr<Chunk> pending;  // handed over, not yet written
  std::unique_ptr<Chunk> spare;    // written, to be reused
  std::exception_ptr error;
  bool stop = false;
  std::thread helper;

  Impl(Sink s, McapWriterOptions o) : sink(std::move(s)), options(std::move(o)) {
    zstd = ZSTD_createCCtx();
    if (zstd == nullptr) throw std::runtime_error("MCAP: zstd context");
    ZSTD_CCtx_setParameter(zstd, ZSTD_c_compressionLevel, options.zstd_level);
    filling->records.reserve(options.chunk_bytes + 64 * 1024);
    out.assign(kMagic);
    const std::size_t at = begin_record(out, kHeader);
    put_string(out, options.profile);
    put_string(out, options.library);
    end_record(out, at);
    emit(out);
    if (options.threaded) helper = std::thread([this] { run(); });
  }

  ~Impl() {
    ok = false;  // without finish(): a chunk still handed over is not written
    stop_helper();
    ZSTD_freeCCtx(zstd);
  }

  void stop_helper() {
    if (!helper.joinable()) return;
    {
      std::lock_guard lock(mutex);
      stop = true;
    }
    changed.notify_all();
    helper.join();
  }

  void emit(std::string_view bytes) {
    if (!ok.load(std::memory_order_relaxed)) return;
    data_crc = mcap_crc32(data_crc, bytes);
    offset += bytes.size();
    if (!sink(bytes)) ok = false;
    written.store(offset, std::memory_order_relaxed);
  }

  void run() {
    std::unique_lock lock(mutex);
    for (;;) {
      changed.wait(lock, [this] { return stop || pending != nullptr; });
      if (pending == nullptr) return;
      Chunk& chunk = *pending;
      lock.unlock();
      try {
        write_chunk(chunk);
      } catch (...) {
        lock.lock();
        error = std::current_exception();
        ok = false;
        lock.unlock();
      }
      chunk.clear();
      lock.lock();
      spare = std::move(pending);
      changed.notify_all();
    }
  }

  // The chunk record, compressed, and its message indexes.
  void write_chunk(const Chunk& chunk) {
    if (!ok.load(std::memory_order_relaxed)) return;
    const std::string& records = chunk.records;
    const std::uint32_t crc = options.chunk_crc ? mcap_crc32(0, records) : 0;
    compressed.resize(ZSTD_compressBound(records.size()));
    const std::size_t size = ZSTD_compress2(zstd, compressed.data(), compressed.size(), records.data(), records.size());
    if (ZSTD_isError(size)) throw std::runtime_error(std::string("MCAP: zstd: ") + ZSTD_getErrorName(size));
    out.clear();
    const std::size_t at = begin_record(out, kChunk);
    put_u64(out, chunk.start_ns);
    put_u64(out, chunk.end_ns);
    put_u64(out, records.size());
    put_u32(out, crc);
    put_string(out, kCompression);
    put_u64(out, size);
    out.append(compressed.data(), size);
    end_record(out, at);
    ChunkIndex index{chunk.start_ns, chunk.end_ns, offset, out.size(), {}, 0, size, records.size()};
    const std::size_t indexes_at = out.size();
    for (std::size_t c = 0; c < chunk.index.size(); ++c) {
      const auto& entries = chunk.index[c];
      if (entries.empty()) continue;
      index.message_index_offsets.emplace_back(static_cast<std::uint16_t>(c + 1), offset + out.size());
      const std::size_t record_at = begin_record(out, kMessageIndex);
      put_u16(out, static_cast<std::uint16_t>(c + 1));
      put_u32(out, static_cast<std::uint32_t>(entries.size() * 16));
      for (const auto& [log_ns, message_offset] : entries) {
        put_u64(out, log_ns);
        put_u64(out, message_offset);
      }
      end_record(out, record_at);
    }
    index.message_index_length = out.size() - indexes_at;
    chunk_indexes.push_back(std::move(index));
    emit(out);
  }

  void wait_idle() {
    if (!helper.joinable()) return;
    std::unique_lock lock(mutex);
    changed.wait(lock, [this] { return pending == nullptr; });
  }

  void flush_chunk() {
    if (filling->records.empty()) return;
    if (!helper.joinable()) {
      write_chunk(*filling);
      filling->clear();
      return;
    }
    std::unique_lock lock(mutex);
    changed.wait(lock, [this] { return pending == nullptr; });
    pending = std::move(filling);
    if (spare) {
      filling = std::move(spare);
    } else {
      filling = std::make_unique<Chunk>();
      filling->records.reserve(options.chunk_bytes + 64 * 1024);
    }
    filling->index.resize(channels.size());
    lock.unlock();
    changed.notify_all();
  }

  void rethrow() {
    std::lock_guard lock(mutex);
    if (error) std::rethrow_exception(error);
  }

  void ensure_in_data(std::uint16_t channel_id) {
    ChannelInfo& channel = channels.at(channel_id - 1);
    if (channel.in_data) return;
    if (channel.schema_id != 0) {
      Schema& schema = schemas.at(channel.schema_id - 1);
      if (!schema.in_data) put_schema(filling->records, channel.schema_id, schema);
      schema.in_data = true;
    }
    put_channel(filling->records, channel_id, channel);
    channel.in_data = true;
  }

  std::string summary() {
    std::string s;
    struct Group {
      std::uint8_t op;
      std::uint64_t start, length;
    };
    std::vector<Group> groups;
    const std::uint64_t summary_start = offset;
    auto group = [&](std::uint8_t op, auto&& write) {
      const std::size_t at = s.size();
      write();
      if (s.size() > at) groups.push_back({op, summary_start + at, s.size() - at});
    };
    group(kSchema, [&] {
      for (std::size_t i = 0; i < schemas.size(); ++i) put_schema(s, static_cast<std::uint16_t>(i + 1), schemas[i]);
    });
    group(kChannel, [&] {
      for (std::size_t i = 0; i < channels.size(); ++i) put_channel(s, static_cast<std::uint16_t>(i + 1), channels[i]);
    });
    group(kStatistics, [&] {
      const std::size_t at = begin_record(s, kStatistics);
      put_u64(s, messages);
      put_u16(s, static_cast<std::uint16_t>(schemas.size()));
      put_u32(s, static_cast<std::uint32_t>(channels.size()));
      put_u32(s, 0);  // attachments
      put_u32(s, metadata_count);
      put_u32(s, static_cast<std::uint32_t>(chunk_indexes.size()));
      put_u64(s, start_ns);
      put_u64(s, end_ns);
      std::uint32_t bytes = 0;
      for (const std::uint64_t n : channel_counts) bytes += n > 0 ? 10 : 0;
      put_u32(s, bytes);
      for (std::size_t i = 0; i < channel_counts.size(); ++i) {
        if (channel_counts[i] == 0) continue;
        put_u16(s, static_cast<std::uint16_t>(i + 1));
        put_u64(s, channel_counts[i]);
      }
      end_record(s, at);
    });
    group(kMetadataIndex, [&] {
      for (const MetadataIndex& m : metadata_indexes) {
        const std::size_t at = begin_record(s, kMetadataIndex);
        put_u64(s, m.offset);
        put_u64(s, m.length);
        put_string(s, m.name);
        end_record(s, at);
      }
    });
    group(kChunkIndex, [&] {
      for (const ChunkIndex& c : chunk_indexes) {
        const std::size_t at = begin_record(s, kChunkIndex);
        put_u64(s, c.start_ns);
        put_u64(s, c.end_ns);
        put_u64(s, c.offset);
        put_u64(s, c.length);
        put_u32(s, static_cast<std::uint32_t>(c.message_index_offsets.size() * 10));
        for (const auto& [id, at_offset] : c.message_index_offsets) {
          put_u16(s, id);
          put_u64(s, at_offset);
        }
        put_u64(s, c.message_index_length);
        put_string(s, kCompression);
        put_u64(s, c.compressed_size);
        put_u64(s, c.uncompressed_size);
        end_record(s, at);
      }
    });
    const std::uint64_t summary_offset_start = summary_start + s.size();
    for (const Group& g : groups) {
      const std::size_t at = begin_record(s, kSummaryOffset);
      put_u8(s, g.op);
      put_u64(s, g.start);
      put_u64(s, g.length);
      end_record(s, at);
    }
    put_u8(s, kFooter);
    put_u64(s, 20);
    put_u64(s, summary_start);
    put_u64(s, summary_offset_start);
    put_u32(s, mcap_crc32(0, s));
    s.append(kMagic);
    return s;
  }
};

McapWriter::McapWriter(Sink sink, McapWriterOptions options)
    : impl_(std::make_unique<Impl>(std::move(sink), std::move(options))) {}

McapWriter::~McapWriter() = default;

std::uint16_t McapWriter::add_schema(std::string_view name, std::string_view encoding, std::string_view data) {
  impl_->schemas.push_back({std::string(name), std::string(encoding), std::string(data)});
  return static_cast<std::uint16_t>(impl_->schemas.size());
}

std::uint16_t McapWriter::add_channel(std::uint16_t schema_id, std::string_view topic,
                                      std::string_view message_encoding,
                                      const std::map<std::string, std::string>& metadata) {
  if (schema_id > impl_->schemas.size()) throw std::invalid_argument("MCAP: unknown schema id");
  impl_->channels.push_back({schema_id, std::string(topic), std::string(message_encoding), metadata});
  impl_->channel_counts.push_back(0);
  impl_->filling->index.resize(impl_->channels.size());
  return static_cast<std::uint16_t>(impl_->channels.size());
}

bool McapWriter::add_metadata(std::string_view name, const std::map<std::string, std::string>& metadata) {
  Impl& d = *impl_;
  d.flush_chunk();
  d.wait_idle();
  d.rethrow();
  d.out.clear();
  const std::size_t at = begin_record(d.out, kMetadata);
  put_string(d.out, name);
  put_string_map(d.out, metadata);
  end_record(d.out, at);
  d.metadata_indexes.push_back({d.offset, d.out.size(), std::string(name)});
  ++d.metadata_count;
  d.emit(d.out);
  return ok();
}

std::string& McapWriter::begin_message(std::uint16_t channel_id, std::uint32_t sequence, std::uint64_t log_time_ns,
                                       std::uint64_t publish_time_ns) {
  Impl& d = *impl_;
  if (channel_id == 0 || channel_id > d.channels.size()) throw std::invalid_argument("MCAP: unknown channel id");
  d.ensure_in_data(channel_id);
  std::string& r = d.filling->records;
  d.message_at = begin_record(r, kMessage) - 1;
  put_u16(r, channel_id);
  put_u32(r, sequence);
  put_u64(r, log_time_ns);
  put_u64(r, publish_time_ns);
  d.message_channel = channel_id;
  d.message_log_ns = log_time_ns;
  return r;
}

bool McapWriter::end_message() {
  Impl& d = *impl_;
  Chunk& c = *d.filling;
  patch_u64(c.records, d.message_at + 1, c.records.size() - d.message_at - 9);
  c.index[d.message_channel - 1].emplace_back(d.message_log_ns, d.message_at);
  const std::uint64_t t = d.message_log_ns;
  if (!c.has_messages) {
    c.start_ns = c.end_ns = t;
    c.has_messages = true;
  } else {
    c.start_ns = std::min(c.start_ns, t);
    c.end_ns = std::max(c.end_ns, t);
  }
  if (d.messages == 0) {
    d.start_ns = d.end_ns = t;
  } else {
    d.start_ns = std::min(d.start_ns, t);
    d.end_ns = std::max(d.end_ns, t);
  }
  ++d.messages;
  ++d.channel_counts[d.message_channel - 1];
  if (c.records.size() >= d.options.chunk_bytes) d.flush_chunk();
  return d.ok.load(std::memory_order_relaxed);
}

bool McapWriter::write_message(std::uint16_t channel_id, std::uint32_t sequence, std::uint64_t log_time_ns,
                               std::uint64_t publish_time_ns, std::string_view data) {
  begin_message(channel_id, sequence, log_time_ns, publish_time_ns).append(data);
  return end_message();
}

bool McapWriter::finish() {
  Impl& d = *impl_;
  if (d.finished) throw std::logic_error("MCAP: finish() twice");
  d.finished = true;
  d.flush_chunk();
  d.wait_idle();
  d.stop_helper();
  d.rethrow();
  if (!ok()) return false;
  d.out.clear();
  put_u8(d.out, kDataEnd);
  put_u64(d.out, 4);
  put_u32(d.out, d.data_crc);
  d.emit(d.out);
  d.emit(d.summary());
  return ok();
}

bool McapWriter::ok() const noexcept { return impl_->ok.load(); }
std::uint64_t McapWriter::message_count() const noexcept { return impl_->messages; }
std::uint64_t McapWriter::bytes_written() const noexcept { return impl_->written.load(); }

}  // namespace softarm::server
