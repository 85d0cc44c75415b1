#include "fmt/format.h"
#include "pipeline/io/errors.hpp"
#include "validation/experiments/experiments.hpp"

namespace twin::validation {

void ExperimentOptions::Check() const {
  sgbm.Check();
  if (captures < 2)
    throw InputError(fmt::format("ExperimentOptions.captures must be >= 2, got {}", captures));
  if (out_dir.empty()) throw InputError("ExperimentOptions.out_dir is empty");
}

}  // namespace twin::validation
