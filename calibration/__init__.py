"""Display geometry, gamma/luminance and photodiode-measured latency calibration."""
