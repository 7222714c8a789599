"""What runs on a drone: control, vision, SLAM, navigation and policies."""
