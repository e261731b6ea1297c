# ROS 2 MCAP logs from an Autoware-like stack (autoware_perception_msgs or the legacy
# autoware_auto_perception_msgs layout). The map comes from the MCAP attachment unless --map is given.
recipe_version: 1
name: autoware_mcap
source_type: autoware-mcap
licence: "unknown (set the licence of your logs here)"
provenance: "Autoware MCAP logs"
ingest:
  allow_partial: false
  topics:
    objects: /perception/object_recognition/tracking/objects
    signals: /perception/traffic_light_recognition/traffic_signals
    odometry: /localization/kinematic_state
