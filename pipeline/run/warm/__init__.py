"""The warm runner: a process that imported the pipeline once and forks each `drawlab run`."""
