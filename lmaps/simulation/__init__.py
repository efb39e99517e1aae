"""The paper's simulation experiment: environments, a destructive miller, paths, a simulated sensor."""
