"""Movers: the Unhelkar lab's box-push team task, the robot as the second mover (issue 44)."""
