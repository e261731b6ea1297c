"""Pipeline stages: pure functions over partitions (one log, one map, one batch of events)."""
