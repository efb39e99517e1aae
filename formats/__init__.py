"""File formats: recording readers and the HDF5 artefacts of lmaps (session, map, models)."""
