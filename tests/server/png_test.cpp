// server/png.*: our PNG encoder, decoded by an independent decoder (OpenCV's imgcodecs, which
// the server no longer links): every pixel comes back as it went in.
#include "server/png.hpp"

#include <gtest/gtest.h>

#include <cstdint>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <random>
#include <stdexcept>
#include <vector>

namespace softarm::server {
namespace {

// Decodes with OpenCV (BGR, as it returns colour images) and compares with the BGR source.
void expect_round_trip(const cv::Mat& bgr, const PngOptions& options = {}) {
  const std::vector<std::uint8_t> png = encode_png({bgr.data, bgr.step * static_cast<std::size_t>(bgr.rows)}, bgr.cols,
                                                   bgr.rows, bgr.step, PixelOrder::kBgr, options);
  ASSERT_GT(png.size(), 8u);
  const cv::Mat decoded = cv::imdecode(png, cv::IMREAD_UNCHANGED);
  ASSERT_FALSE(decoded.empty()) << "OpenCV could not decode our PNG";
  ASSERT_EQ(decoded.type(), CV_8UC3);
  ASSERT_EQ(decoded.cols, bgr.cols);
  ASSERT_EQ(decoded.rows, bgr.rows);
  cv::Mat diff;
  cv::absdiff(decoded, bgr, diff);
  EXPECT_EQ(cv::countNonZero(diff.reshape(1)), 0) << "pixels differ";
}

TEST(Png, SolidColoursRoundTrip) {
  expect_round_trip(cv::Mat(7, 5, CV_8UC3, cv::Scalar(255, 255, 255)));
  expect_round_trip(cv::Mat(3, 9, CV_8UC3, cv::Scalar(10, 200, 30)));
  expect_round_trip(cv::Mat(1, 1, CV_8UC3, cv::Scalar(1, 2, 3)));
}

TEST(Png, NoiseAndGradientsRoundTripAtEveryOption) {
  std::mt19937 rng(13);
  cv::Mat noise(61, 97, CV_8UC3);
  for (int y = 0; y < noise.rows; ++y)
    for (int x = 0; x < noise.cols * 3; ++x) noise.ptr<std::uint8_t>(y)[x] = static_cast<std::uint8_t>(rng());
  expect_round_trip(noise);
  expect_round_trip(noise, PngOptions{9, false});
  cv::Mat gradient(64, 256, CV_8UC3);
  for (int y = 0; y < gradient.rows; ++y)
    for (int x = 0; x < gradient.cols; ++x)
      gradient.at<cv::Vec3b>(y, x) = cv::Vec3b(static_cast<std::uint8_t>(x), static_cast<std::uint8_t>(255 - x),
                                               static_cast<std::uint8_t>((x * y) & 0xff));
  expect_round_trip(gradient);
}

TEST(Png, ChannelOrderIsHonoured) {
  // One red pixel given as RGB must decode (BGR) to (0, 0, 255).
  const std::vector<std::uint8_t> rgb{255, 0, 0, 0, 255, 0};
  const std::vector<std::uint8_t> png = encode_png(rgb, 2, 1, 6, PixelOrder::kRgb);
  const cv::Mat decoded = cv::imdecode(png, cv::IMREAD_UNCHANGED);
  ASSERT_EQ(decoded.type(), CV_8UC3);
  EXPECT_EQ(decoded.at<cv::Vec3b>(0, 0), cv::Vec3b(0, 0, 255));
  EXPECT_EQ(decoded.at<cv::Vec3b>(0, 1), cv::Vec3b(0, 255, 0));
}

TEST(Png, RowsOfAWiderBufferAreEncodedWithoutThePadding) {
  cv::Mat wide(20, 40, CV_8UC3, cv::Scalar(0, 0, 0));
  cv::randu(wide, cv::Scalar::all(0), cv::Scalar::all(255));
  expect_round_trip(wide(cv::Rect(3, 2, 17, 11)));  // a view: step is the parent's
}

TEST(Png, RefusesAnEmptyImageOrAShortBuffer) {
  const std::vector<std::uint8_t> few(5);
  EXPECT_THROW(encode_png(few, 0, 1, 3, PixelOrder::kRgb), std::invalid_argument);
  EXPECT_THROW(encode_png(few, 2, 1, 6, PixelOrder::kRgb), std::invalid_argument);
  EXPECT_THROW(encode_png(few, 1, 1, 2, PixelOrder::kRgb), std::invalid_argument);
}

}  // namespace
}  // namespace softarm::server
