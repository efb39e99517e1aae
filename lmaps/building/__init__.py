"""Building maps from recordings: tip positions and motion directions at classification
times, the grid, and the map entries."""
