"""The parts of :mod:`rotr_data.shards` (which re-exports their public names): the format, the writer."""
