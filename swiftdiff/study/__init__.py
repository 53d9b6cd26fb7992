"""The search service: study specs, the storage boundary, sampling, studies and their inputs, workers and launch."""
