"""What the robot is asked to do: references, disturbances, the named scenarios."""
