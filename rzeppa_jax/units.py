"""Engineering units in SI: multiply a value in the unit to get SI, divide to display."""

import math

RPM = 2.0 * math.pi / 60.0  # rad/s per rpm
DEG = math.pi / 180.0  # rad per degree
MM = 1e-3  # m per mm
