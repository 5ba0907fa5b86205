#include "db/sample_columns.hpp"
