"""Local sensors: force and audio features, classifiers, fusion of contact-state timelines."""
