"""Learning the robot's model of the human: no-communication demonstrations (`demonstrations`),
fitting and scoring the interim AMM (`fitting`), and model files (`model_file`)."""
