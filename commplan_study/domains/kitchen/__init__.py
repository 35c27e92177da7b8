"""The kitchen of the paper (Sec. 3, Appendix D): a person makes sandwiches while the robot arm
fills cups, and CommPlan decides when to say what. Registered as `[task] domain = "kitchen"`,
the default; its task, communication and human models are `planner.kitchen`, its person
`humans.simulated`."""
