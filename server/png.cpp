#include "server/png.hpp"

#include <zlib.h>

#include <array>
#include <stdexcept>
#include <string>

namespace softarm::server {
namespace {

constexpr std::array<std::uint8_t, 8> kSignature{0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
constexpr std::size_t kBytesPerPixel = 3;
constexpr std::uint8_t kFilterSub = 1;

void put_u32(std::uint8_t* at, std::uint32_t v) {
  at[0] = static_cast<std::uint8_t>(v >> 24);
  at[1] = static_cast<std::uint8_t>(v >> 16);
  at[2] = static_cast<std::uint8_t>(v >> 8);
  at[3] = static_cast<std::uint8_t>(v);
}

// A chunk: length, type, data, and the CRC-32 of type and data (PNG spec, 5.3). Written into a
// buffer sized up front (GCC 12 at -O3 misreports small vector appends as overflows).
void put_chunk(std::vector<std::uint8_t>& out, const char (&type)[5], std::span<const std::uint8_t> data) {
  const std::size_t at = out.size();
  out.resize(at + 12 + data.size());  // length, type, data, CRC
  std::uint8_t* p = out.data() + at;
  put_u32(p, static_cast<std::uint32_t>(data.size()));
  for (int k = 0; k < 4; ++k) p[4 + k] = static_cast<std::uint8_t>(type[k]);
  for (std::size_t k = 0; k < data.size(); ++k) p[8 + k] = data[k];
  const uLong crc = crc32(crc32(0L, Z_NULL, 0), p + 4, static_cast<uInt>(4 + data.size()));
  put_u32(p + 8 + data.size(), static_cast<std::uint32_t>(crc));
}

}  // namespace

std::vector<std::uint8_t> encode_png(std::span<const std::uint8_t> pixels, int width_px, int height_px,
                                     std::size_t row_stride_bytes, PixelOrder order, const PngOptions& options) {
  if (width_px <= 0 || height_px <= 0) throw std::invalid_argument("png: the image is empty");
  const std::size_t width = static_cast<std::size_t>(width_px);
  const std::size_t height = static_cast<std::size_t>(height_px);
  const std::size_t row_bytes = width * kBytesPerPixel;
  if (row_stride_bytes < row_bytes || pixels.size() < row_stride_bytes * (height - 1) + row_bytes) {
    throw std::invalid_argument("png: the pixel buffer is smaller than the image");
  }

  // Scanlines: a filter byte, then each byte minus the same channel of the pixel to its left
  // (Sub, PNG spec 9.2), channels in R, G, B order.
  const std::size_t line_bytes = 1 + row_bytes;
  std::vector<std::uint8_t> lines(line_bytes * height);
  const std::array<std::size_t, 3> channel =
      order == PixelOrder::kRgb ? std::array<std::size_t, 3>{0, 1, 2} : std::array<std::size_t, 3>{2, 1, 0};
  for (std::size_t y = 0; y < height; ++y) {
    const std::uint8_t* src = pixels.data() + y * row_stride_bytes;
    std::uint8_t* dst = lines.data() + y * line_bytes;
    *dst++ = kFilterSub;
    std::array<std::uint8_t, 3> left{0, 0, 0};
    for (std::size_t x = 0; x < width; ++x, src += kBytesPerPixel) {
      for (std::size_t c = 0; c < 3; ++c) {
        const std::uint8_t v = src[channel[c]];
        *dst++ = static_cast<std::uint8_t>(v - left[c]);
        left[c] = v;
      }
    }
  }

  z_stream z{};
  if (deflateInit2(&z, options.zlib_level, Z_DEFLATED, 15, 8, options.run_length ? Z_RLE : Z_DEFAULT_STRATEGY) !=
      Z_OK) {
    throw std::runtime_error("png: deflateInit2 failed");
  }
  std::vector<std::uint8_t> idat(deflateBound(&z, static_cast<uLong>(lines.size())));
  z.next_in = lines.data();
  z.avail_in = static_cast<uInt>(lines.size());
  z.next_out = idat.data();
  z.avail_out = static_cast<uInt>(idat.size());
  const int rc = deflate(&z, Z_FINISH);
  idat.resize(z.total_out);
  deflateEnd(&z);
  if (rc != Z_STREAM_END) throw std::runtime_error("png: deflate failed (" + std::to_string(rc) + ")");

  std::vector<std::uint8_t> out;
  constexpr std::size_t kChunkBytes = 12;  // length, type, CRC
  out.reserve(kSignature.size() + 3 * kChunkBytes + 13 + idat.size());
  out.resize(kSignature.size());
  for (std::size_t k = 0; k < kSignature.size(); ++k) out[k] = kSignature[k];
  std::array<std::uint8_t, 13> header{};
  put_u32(header.data(), static_cast<std::uint32_t>(width));
  put_u32(header.data() + 4, static_cast<std::uint32_t>(height));
  header[8] = 8;  // bits per channel; then truecolour, deflate, filter set 0, no interlace
  header[9] = 2;
  put_chunk(out, "IHDR", header);
  put_chunk(out, "IDAT", idat);
  put_chunk(out, "IEND", {});
  return out;
}

}  // namespace softarm::server
