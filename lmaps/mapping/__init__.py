"""The map from local sensors: grid, labels, shapes, histories, insertion, queries, views."""
