"""agile_nav: agile, anisotropy-aware navigation for quadruped robots (ROS 2 Jazzy)."""
