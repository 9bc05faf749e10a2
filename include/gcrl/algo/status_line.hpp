// One line of training status on a terminal, redrawn in place at most every few tenths of a
// second; off a terminal (a log file) a new line every ~10 s instead. It also holds the pieces
// the training displays share: the bar of the done fraction, steps/s and the time left.
#pragma once

#include <chrono>
#include <cstdarg>
#include <cstdint>
#include <cstdio>

#include <unistd.h>

#include "gcrl/algo/training_events.hpp"

namespace gcrl::algo {

class StatusLine {
 public:
  explicit StatusLine(std::FILE* out = stderr, double seconds_between_draws = 0.25)
      : out_(out), interactive_(isatty(fileno(out)) != 0), interval_(interactive_ ? seconds_between_draws : 10.0) {}

  // Whether to draw now: the first and the final draw always, the others once per interval.
  bool due(bool final) {
    const auto now = std::chrono::steady_clock::now();
    if (drawn_ && !final && std::chrono::duration<double>(now - last_draw_).count() < interval_) return false;
    last_draw_ = now;
    drawn_ = true;
    return true;
  }

  // Draws the line (printf-style) over the last one.
  [[gnu::format(printf, 2, 3)]] void draw(const char* format, ...) {
    std::fputs(interactive_ ? "\r" : "", out_);
    std::va_list arguments;
    va_start(arguments, format);
    std::vfprintf(out_, format, arguments);
    va_end(arguments);
    std::fputs(interactive_ ? "\x1b[K" : "\n", out_);
    mid_line_ = interactive_;
    std::fflush(out_);
  }

  // A line of its own (a warning); the status line resumes below it.
  [[gnu::format(printf, 2, 3)]] void print_line(const char* format, ...) {
    finish();
    std::va_list arguments;
    va_start(arguments, format);
    std::vfprintf(out_, format, arguments);
    va_end(arguments);
    std::fputc('\n', out_);
    std::fflush(out_);
  }

  // Ends the line drawn in place, so that later output starts on a line of its own.
  void finish() {
    if (mid_line_) std::fputc('\n', out_);
    mid_line_ = false;
  }

 private:
  std::FILE* out_;
  bool interactive_;
  double interval_;
  bool drawn_ = false;
  bool mid_line_ = false;  // the cursor sits at the end of a line drawn in place
  std::chrono::steady_clock::time_point last_draw_{};
};

// The common head of a training status line: the bar, the percentage, steps and steps/s
// (of this session, so a resumed run's rate is its own) and the time left.
struct ProgressText {
  static constexpr int bar_width = 28;
  char bar[bar_width + 1];
  double percent;
  double steps_per_second;
  char time_left[48];
};

inline ProgressText progress_text(const ProgressEvent& event) {
  ProgressText text{};
  const double fraction = event.total_steps > 0 ? double(event.step) / double(event.total_steps) : 1.0;
  const int filled = static_cast<int>(fraction * ProgressText::bar_width);
  for (int i = 0; i < ProgressText::bar_width; ++i) text.bar[i] = i < filled ? '#' : '.';
  text.bar[ProgressText::bar_width] = '\0';
  text.percent = 100 * fraction;
  text.steps_per_second =
      event.session_seconds > 0 ? double(event.step - event.session_start_step) / event.session_seconds : 0.0;
  const double left = text.steps_per_second > 0 ? double(event.total_steps - event.step) / text.steps_per_second : 0;
  const auto s = static_cast<long long>(left + 0.5);
  if (s >= 3600)
    std::snprintf(text.time_left, sizeof text.time_left, "%lldh%02lldm", s / 3600, (s / 60) % 60);
  else
    std::snprintf(text.time_left, sizeof text.time_left, "%2lldm%02llds", s / 60, s % 60);
  return text;
}

}  // namespace gcrl::algo
