#include "hardware/plant.hpp"
