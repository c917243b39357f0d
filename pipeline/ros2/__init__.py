"""ROS 2: CDR messages as numpy arrays, bags in, navigation results out as ROS 2 messages."""
