"""File formats: video streams, labels, state files (CSV/EXR), model bundle, atomic writes."""
