"""The ROS-free core: the data passed between stages, typed errors, configuration, the pipeline."""
