"""Camera imaging: exposure, tone curves and the sensor model between linear light and 8-bit images."""
