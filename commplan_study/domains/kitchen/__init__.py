"""The kitchen of the paper (Sec. 3, Appendix D): a person makes sandwiches while the robot arm
fills cups, and CommPlan decides when to say what. Registered as `[task] domain = "kitchen"`,
the default; its task, communication and human models are `planner.kitchen`; here its protocol
tables (`schema`), person (`simulated`, `model_sampled`, `recorded`, `live`), environment
(`trial`), default models (`models`), robots (`conditions`), learning of its human model
(`learning`), log and replay scenes (`log_scene`, `replay`), benchmarks and `domain`."""
