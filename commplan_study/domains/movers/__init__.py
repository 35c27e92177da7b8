"""Movers, the Unhelkar lab's box-push team task (issue 44): the study's side of it, the
simulated mover and her population, the demonstrations the robot's model is learned from, and
the trial loop. The task, communication and human models are `planner.movers`."""
