"""Run logging: bulk ROS 2 CDR encoding of simulation runs for MCAP (:mod:`.cdr`)."""
