// The run curves' CSV file: rows survive a resume up to the checkpoint's step, a file from
// before columns were added keeps its rows, and a foreign file is refused untouched.
#include <doctest/doctest.h>

#include <string>

#include "../file_helpers.hpp"
#include "gcrl/algo/csv_file.hpp"

using namespace gcrl;
using namespace gcrl::algo;
using testing::read_bytes;
using testing::temp_file;
using testing::write_bytes;

TEST_CASE("CsvFile: a fresh file gets its header and each row at once") {
  const auto path = temp_file("gcrl-csv", "fresh.csv");
  CsvFile file(path, "step,value");
  file.row("%d,%.1f", 0, 1.5);
  CHECK(read_bytes(path) == "step,value\n0,1.5\n");  // flushed: a killed run keeps it
  file.row("%d,%.1f", 10, 2.5);
  CHECK(read_bytes(path) == "step,value\n0,1.5\n10,2.5\n");
}

TEST_CASE("CsvFile: a resume keeps the rows up to the checkpoint's step") {
  const auto path = temp_file("gcrl-csv", "resume.csv");
  write_bytes(path, "step,value\n0,1.0\n10,2.0\n20,3.0\n");
  {
    CsvFile file(path, "step,value", 10);
    CHECK(read_bytes(path) == "step,value\n0,1.0\n10,2.0\n");
    file.row("20,3.5");
  }
  CHECK(read_bytes(path) == "step,value\n0,1.0\n10,2.0\n20,3.5\n");
}

TEST_CASE("CsvFile: rows written before columns were added keep them empty") {
  const auto path = temp_file("gcrl-csv", "older.csv");
  write_bytes(path, "step,value\n0,1.0\n10,2.0\n");
  CsvFile file(path, "step,value,extra,more", 10);
  file.row("20,3.0,0.5,7");
  CHECK(read_bytes(path) == "step,value,extra,more\n0,1.0,,\n10,2.0,,\n20,3.0,0.5,7\n");
}

TEST_CASE("CsvFile: a file with other columns is refused and left as it was") {
  const auto path = temp_file("gcrl-csv", "foreign.csv");
  const std::string foreign = "step,other\n0,1.0\n";
  write_bytes(path, foreign);
  const auto message = testing::error_of([&] { CsvFile file(path, "step,value", 0); });
  CHECK(message.find("its columns are 'step,other', expected 'step,value'") != std::string::npos);
  CHECK(read_bytes(path) == foreign);
  // A prefix of a column name is not a column.
  write_bytes(path, "step,val\n0,1.0\n");
  CHECK_FALSE(testing::error_of([&] { CsvFile file(path, "step,value", 0); }).empty());
}
