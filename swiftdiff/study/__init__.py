"""The search service: study specs, the storage boundary, the coordinator, workers and launch."""
