"""The world a team acts in: the robot model, the controller library, the intruders,
the expert F, the baseline policies and the mission runner (docs/design.md)."""
