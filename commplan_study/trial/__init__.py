"""One trial: the kitchen as a steppable environment (`env`), its logging and real-time wrappers
(`wrappers`), and the loop that runs a robot policy in it (`loop`)."""
