"""The A1-class robot: `a1.xml` (read by MuJoCo and Pinocchio) and its names and limits (`model`)."""
