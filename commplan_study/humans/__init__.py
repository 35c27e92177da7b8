"""The human of a trial: the interface (`base.HumanSource`), the simulated participant and the
distributions of her population, a recorded human replayed open-loop, and a person at a browser
(`live`)."""
