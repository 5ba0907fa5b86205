// A small PNG encoder for the figures (server/plot.cpp): 8-bit RGB, one IDAT chunk, the Sub
// filter on every row, zlib's deflate and crc32. It replaces OpenCV's imgcodecs in the server,
// which maps ~140 shared libraries (GDAL and the rest) into every `softarm` process at startup.
// Not real-time (allocates).
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

namespace softarm::server {

// How the 3 bytes of a pixel are ordered in memory (an OpenCV Mat is BGR).
enum class PixelOrder { kRgb, kBgr };

struct PngOptions {
  // zlib level 1 with run-length matching (Z_RLE) and the Sub filter: what OpenCV's imencode does
  // by default (its fastest setting), so figures cost what they did.
  int zlib_level = 1;
  bool run_length = true;
};

// Encodes `height_px` rows of `width_px` 3-byte pixels, each row starting `row_stride_bytes` after
// the previous one (>= 3 * width_px). Throws std::invalid_argument on an empty or too small
// image buffer and std::runtime_error if zlib fails.
std::vector<std::uint8_t> encode_png(std::span<const std::uint8_t> pixels, int width_px, int height_px,
                                     std::size_t row_stride_bytes, PixelOrder order, const PngOptions& options = {});

}  // namespace softarm::server
