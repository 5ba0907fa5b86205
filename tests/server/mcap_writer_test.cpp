#include "server/mcap_writer.hpp"

#include <gtest/gtest.h>

#include <zlib.h>

#include <set>
#include <string>

#include "tests/server/mcap_reader.hpp"

namespace softarm::server {
namespace {

namespace mcap = softarm::testing::mcap;

std::uint32_t zlib_crc(std::string_view s) {
  return static_cast<std::uint32_t>(crc32(0, reinterpret_cast<const Bytef*>(s.data()), static_cast<uInt>(s.size())));
}

struct Written {
  std::string file;
  int sink_calls = 0;
  std::size_t largest_call = 0;
};

// Two channels on one schema and one on another; `n` messages round-robin, small chunks so there
// are many.
Written write_file(bool threaded, int n, std::size_t chunk_bytes = 4096) {
  Written w;
  McapWriterOptions options;
  options.library = "softarm test";
  options.chunk_bytes = chunk_bytes;
  options.threaded = threaded;
  McapWriter writer(
      [&](std::string_view bytes) {
        w.file.append(bytes);
        ++w.sink_calls;
        w.largest_call = std::max(w.largest_call, bytes.size());
        return true;
      },
      options);
  const std::uint16_t pose = writer.add_schema("foxglove.PoseInFrame", "jsonschema", R"({"type":"object"})");
  const std::uint16_t log = writer.add_schema("foxglove.Log", "jsonschema", R"({"type":"object"})");
  const std::uint16_t a = writer.add_channel(pose, "/a", "json");
  const std::uint16_t b = writer.add_channel(pose, "/b", "json", {{"k", "v"}});
  const std::uint16_t c = writer.add_channel(log, "/c", "json");
  EXPECT_TRUE(writer.add_metadata("trial", {{"id", "7"}, {"name", "x"}}));
  for (int i = 0; i < n; ++i) {
    const std::uint16_t ch = i % 3 == 0 ? a : i % 3 == 1 ? b : c;
    const std::uint64_t t = 1'000'000'000ull + static_cast<std::uint64_t>(i) * 1'000'000ull;
    std::string& out = writer.begin_message(ch, static_cast<std::uint32_t>(i), t, t + 1);
    out += R"({"i":)" + std::to_string(i) + R"(,"pad":"0123456789"})";
    EXPECT_TRUE(writer.end_message());
  }
  EXPECT_TRUE(writer.finish());
  EXPECT_EQ(writer.bytes_written(), w.file.size());
  EXPECT_EQ(writer.message_count(), static_cast<std::uint64_t>(n));
  return w;
}

class McapWriterLayout : public ::testing::TestWithParam<bool> {};

TEST_P(McapWriterLayout, MagicHeaderFooterAndSummaryOffsetsPointAtTheRecords) {
  const Written w = write_file(GetParam(), 3000);
  const std::string& f = w.file;
  const mcap::Footer footer = mcap::read_footer(f);  // both magics
  const auto head = mcap::records(f, 8, 0x01);
  ASSERT_FALSE(head.empty());
  EXPECT_EQ(head.front().op, 0x01);
  mcap::Cursor header(head.front().body);
  EXPECT_EQ(header.string(), "");
  EXPECT_EQ(header.string(), "softarm test");

  // DataEnd sits just before the summary and carries the CRC of everything before it.
  const auto data = mcap::records(f, 8, 0x0F);
  ASSERT_EQ(data.back().op, 0x0F);
  EXPECT_EQ(mcap::Cursor(data.back().body).u32(), zlib_crc(std::string_view(f).substr(0, data.back().offset)));
  EXPECT_EQ(footer.summary_start, data.back().offset + 1 + 8 + 4);

  // Summary: grouped by opcode; the summary offsets name each group's start and length.
  const auto summary = mcap::records(std::string_view(f).substr(0, f.size() - 8), footer.summary_start, 0x02);
  ASSERT_EQ(summary.back().op, 0x02);
  std::map<std::uint8_t, std::pair<std::uint64_t, std::uint64_t>> groups;  // op -> (start, end)
  std::vector<mcap::Record> offsets;
  for (const mcap::Record& r : summary) {
    if (r.op == 0x0E) {
      offsets.push_back(r);
      continue;
    }
    if (r.op == 0x02) continue;
    EXPECT_LT(r.offset, footer.summary_offset_start);
    auto [it, fresh] = groups.try_emplace(r.op, r.offset, r.offset);
    EXPECT_EQ(it->second.second, r.offset) << "records of opcode " << int(r.op) << " are not grouped";
    it->second.second = r.offset + 9 + r.body.size();
    (void)fresh;
  }
  ASSERT_FALSE(offsets.empty());
  EXPECT_EQ(offsets.front().offset, footer.summary_offset_start);
  std::set<std::uint8_t> covered;
  for (const mcap::Record& r : offsets) {
    mcap::Cursor c(r.body);
    const std::uint8_t op = c.u8();
    const std::uint64_t start = c.u64(), length = c.u64();
    ASSERT_TRUE(groups.count(op)) << int(op);
    EXPECT_EQ(start, groups[op].first);
    EXPECT_EQ(start + length, groups[op].second);
    EXPECT_EQ(static_cast<std::uint8_t>(f[start]), op);
    covered.insert(op);
  }
  EXPECT_EQ(covered, (std::set<std::uint8_t>{0x03, 0x04, 0x08, 0x0B, 0x0D}));
  // The footer's CRC: from the summary's start through summary_offset_start.
  EXPECT_EQ(footer.summary_crc,
            zlib_crc(std::string_view(f).substr(footer.summary_start, f.size() - 8 - 4 - footer.summary_start)));
}

TEST_P(McapWriterLayout, StatisticsCountWhatTheChunksHold) {
  const int n = 3000;
  const Written w = write_file(GetParam(), n);
  const mcap::Footer footer = mcap::read_footer(w.file);
  const mcap::Contents contents = mcap::read_all(w.file);
  ASSERT_EQ(contents.messages.size(), static_cast<std::size_t>(n));
  std::map<std::uint16_t, std::uint64_t> per_channel;
  for (std::size_t i = 0; i < contents.messages.size(); ++i) {
    const mcap::Message& m = contents.messages[i];
    EXPECT_EQ(m.sequence, i);
    EXPECT_EQ(m.publish_ns, m.log_ns + 1);
    EXPECT_EQ(m.data, R"({"i":)" + std::to_string(i) + R"(,"pad":"0123456789"})");
    ++per_channel[m.channel_id];
  }
  EXPECT_EQ(contents.topics, (std::map<std::uint16_t, std::string>{{1, "/a"}, {2, "/b"}, {3, "/c"}}));
  EXPECT_EQ(contents.schema_of_channel.at(3), "foxglove.Log");

  int chunks = 0, stats = 0;
  for (const mcap::Record& r : mcap::records(w.file, 8, 0x0F)) chunks += r.op == 0x06;
  for (const mcap::Record& r : mcap::records(w.file, footer.summary_start, 0x02)) {
    if (r.op != 0x0B) continue;
    ++stats;
    mcap::Cursor c(r.body);
    EXPECT_EQ(c.u64(), static_cast<std::uint64_t>(n));  // messages
    EXPECT_EQ(c.u16(), 2);                              // schemas
    EXPECT_EQ(c.u32(), 3u);                             // channels
    EXPECT_EQ(c.u32(), 0u);                             // attachments
    EXPECT_EQ(c.u32(), 1u);                             // metadata
    EXPECT_EQ(c.u32(), static_cast<std::uint32_t>(chunks));
    EXPECT_EQ(c.u64(), 1'000'000'000ull);
    EXPECT_EQ(c.u64(), 1'000'000'000ull + (n - 1) * 1'000'000ull);
    mcap::Cursor counts(c.bytes(c.u32()));
    std::map<std::uint16_t, std::uint64_t> stated;
    while (!counts.done()) {
      const std::uint16_t id = counts.u16();
      stated[id] = counts.u64();
    }
    EXPECT_EQ(stated, per_channel);
  }
  EXPECT_EQ(stats, 1);
  EXPECT_GT(chunks, 5);
}

TEST_P(McapWriterLayout, ChunkIndexesAndMessageIndexesPointAtTheRecords) {
  const Written w = write_file(GetParam(), 3000);
  const std::string& f = w.file;
  const mcap::Footer footer = mcap::read_footer(f);
  std::size_t indexed = 0, chunk_indexes = 0;
  for (const mcap::Record& r : mcap::records(f, footer.summary_start, 0x02)) {
    if (r.op != 0x08) continue;
    ++chunk_indexes;
    mcap::Cursor c(r.body);
    const std::uint64_t start_ns = c.u64(), end_ns = c.u64(), chunk_at = c.u64(), chunk_length = c.u64();
    mcap::Cursor offsets(c.bytes(c.u32()));
    const std::uint64_t index_length = c.u64();
    EXPECT_EQ(c.string(), "zstd");
    const std::uint64_t compressed = c.u64(), uncompressed = c.u64();

    ASSERT_EQ(static_cast<std::uint8_t>(f[chunk_at]), 0x06);
    const auto chunk_records = mcap::records(std::string_view(f).substr(0, chunk_at + chunk_length), chunk_at);
    ASSERT_EQ(chunk_records.size(), 1u);
    EXPECT_EQ(chunk_records[0].body.size() + 9, chunk_length);
    const mcap::Chunk chunk = mcap::read_chunk(chunk_records[0].body);
    EXPECT_EQ(chunk.start_ns, start_ns);
    EXPECT_EQ(chunk.end_ns, end_ns);
    EXPECT_EQ(chunk.uncompressed_size, uncompressed);
    EXPECT_EQ(chunk.records.size(), uncompressed);
    EXPECT_LT(compressed, uncompressed);
    EXPECT_EQ(chunk.crc, zlib_crc(chunk.records));

    // The message indexes follow the chunk; each entry points at a Message of its channel.
    std::uint64_t index_bytes = 0;
    while (!offsets.done()) {
      const std::uint16_t channel = offsets.u16();
      const std::uint64_t at = offsets.u64();
      ASSERT_EQ(static_cast<std::uint8_t>(f[at]), 0x07);
      ASSERT_GE(at, chunk_at + chunk_length);
      const auto index = mcap::records(std::string_view(f).substr(0, chunk_at + chunk_length + index_length), at, 0x07);
      mcap::Cursor ic(index.front().body);
      EXPECT_EQ(ic.u16(), channel);
      mcap::Cursor entries(ic.bytes(ic.u32()));
      index_bytes += 9 + index.front().body.size();
      while (!entries.done()) {
        const std::uint64_t log_ns = entries.u64(), message_at = entries.u64();
        ASSERT_LT(message_at, chunk.records.size());
        ASSERT_EQ(static_cast<std::uint8_t>(chunk.records[message_at]), 0x05);
        const auto message = mcap::records(chunk.records, message_at, 0x05);
        const mcap::Message m = mcap::read_message(message.front().body);
        EXPECT_EQ(m.channel_id, channel);
        EXPECT_EQ(m.log_ns, log_ns);
        EXPECT_GE(log_ns, start_ns);
        EXPECT_LE(log_ns, end_ns);
        ++indexed;
      }
    }
    EXPECT_EQ(index_bytes, index_length);
  }
  EXPECT_EQ(indexed, 3000u);  // every message is indexed
  EXPECT_GT(chunk_indexes, 5u);
}

TEST_P(McapWriterLayout, SchemasAndChannelsComeBeforeTheirFirstMessageInTheData) {
  const Written w = write_file(GetParam(), 10);
  std::set<std::uint16_t> schemas, channels;
  for (const mcap::Record& r : mcap::records(w.file, 8, 0x0F)) {
    if (r.op != 0x06) continue;
    const mcap::Chunk chunk = mcap::read_chunk(r.body);
    for (const mcap::Record& inner : mcap::records(chunk.records)) {
      mcap::Cursor c(inner.body);
      if (inner.op == 0x03) schemas.insert(c.u16());
      if (inner.op == 0x04) {
        const std::uint16_t id = c.u16();
        EXPECT_TRUE(schemas.count(c.u16()));
        channels.insert(id);
      }
      if (inner.op == 0x05) {
        EXPECT_TRUE(channels.count(c.u16()));
      }
    }
  }
  EXPECT_EQ(channels.size(), 3u);
}

INSTANTIATE_TEST_SUITE_P(Threaded, McapWriterLayout, ::testing::Bool());

TEST(McapWriter, IsStreamedAChunkAtATime) {
  // 200k messages of ~40 bytes: ~8 MB of records in 64 KiB chunks; no sink call holds more than
  // a chunk (compressed) and its indexes.
  const Written w = write_file(true, 200'000, 64 * 1024);
  EXPECT_GT(w.sink_calls, 20);
  EXPECT_LT(w.largest_call, 64u * 1024);
  EXPECT_EQ(mcap::read_all(w.file).messages.size(), 200'000u);
}

TEST(McapWriter, ASinkThatRefusesStopsTheWriter) {
  for (const bool threaded : {false, true}) {
    int calls = 0;
    McapWriterOptions options;
    options.chunk_bytes = 1024;
    options.threaded = threaded;
    McapWriter writer([&](std::string_view) { return ++calls < 3; }, options);
    const std::uint16_t ch = writer.add_channel(writer.add_schema("s", "jsonschema", "{}"), "/t", "json");
    int written = 0;
    while (writer.write_message(ch, 0, 1, 1, std::string(100, 'x')) && written < 100'000) ++written;
    EXPECT_LT(written, 100'000);
    EXPECT_FALSE(writer.finish());
    EXPECT_EQ(calls, 3);  // nothing after the refusal
  }
}

}  // namespace
}  // namespace softarm::server
