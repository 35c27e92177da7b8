"""The human of a trial: the interface (`base.HumanSource`), the simulated participant, a recorded
human replayed open-loop, and (later) a person at a browser."""
