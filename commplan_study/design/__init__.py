"""The study design: the protocol file (`protocol`) and the counterbalanced schedule (`schedule`)."""
