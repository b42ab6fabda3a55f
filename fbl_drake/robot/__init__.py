"""A robot reached over LCM: Drake's iiwa protocol, the stand-in robot, learning from the
robot's own motion, and the learned law deployed (docs/robot.md)."""
