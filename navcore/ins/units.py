"""Unit conversion constants. Each name carries both units: ``X_TO_Y`` multiplies a value
in X to give it in Y. SI inside navcore; these are used only at the edges."""

import math

DEG_TO_RAD = math.pi / 180.0
RAD_TO_DEG = 180.0 / math.pi
DEG_PER_H_TO_RAD_PER_S = DEG_TO_RAD / 3600.0
RAD_PER_S_TO_DEG_PER_H = 1.0 / DEG_PER_H_TO_RAD_PER_S
DEG_PER_SQRT_H_TO_RAD_PER_SQRT_S = DEG_TO_RAD / 60.0  # angle random walk
G0_M_PER_S2 = 9.80665  # standard gravity (CGPM 1901), for "g" units only
G_TO_M_PER_S2 = G0_M_PER_S2
MG_TO_M_PER_S2 = 1e-3 * G0_M_PER_S2
UG_TO_M_PER_S2 = 1e-6 * G0_M_PER_S2
PPM_TO_RATIO = 1e-6
KNOT_TO_M_PER_S = 1852.0 / 3600.0
KM_PER_H_TO_M_PER_S = 1000.0 / 3600.0
NS_TO_S = 1e-9
S_TO_NS = 1_000_000_000
