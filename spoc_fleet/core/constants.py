"""Physical constants every model shares (one value, one name)."""

GRAVITY_MPS2 = 9.80665  # standard gravity, m/s^2 (CGPM 1901; ISO 80000-3); also JSBSim's and ArduPilot's GRAVITY_MSS
