// gcrl::Error: the one exception type for mistakes a user can make (bad files,
// wrong shapes, invalid configs, NaN losses). Programming errors are asserts.
#pragma once

#include <stdexcept>
#include <string>

namespace gcrl {

class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& message) : std::runtime_error("gcrl: " + message) {}
};

}  // namespace gcrl
