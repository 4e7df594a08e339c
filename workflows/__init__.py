"""multisinter.workflows: scene files, orchestration, the store and the command line."""
