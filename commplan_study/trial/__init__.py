"""One trial of any domain: its logging and real-time wrappers (`wrappers`), the loop that runs a
robot policy in the domain's environment (`loop`), and that environment as a PettingZoo
`ParallelEnv` (`parallel`). The environments are the domains' (the kitchen's
`domains.kitchen.trial.KitchenEnv`)."""
