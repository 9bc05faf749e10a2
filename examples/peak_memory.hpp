// The peak memory the example programs' summaries report.
#pragma once

#include <sys/resource.h>

namespace examples {

// The process's peak resident memory so far, in MiB (Linux reports ru_maxrss in KiB).
inline double peak_rss_mb() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return double(usage.ru_maxrss) / 1024.0;
}

}  // namespace examples
