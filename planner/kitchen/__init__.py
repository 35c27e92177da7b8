"""The kitchen of Sec. 3 as a POMDP for the solver: task, communication, the robot's model of the
human, the derived POMDP, and the robot's policies."""
