"""Tool calibration (pivot) and compliance (deflection under load)."""
