# Defaults of the scan-simulator node (imgp_mapping/nodes/simulator.py).
simulator:
  ros__parameters:
    # scans published per second
    rate: 10.0
    # start again after the last scan
    loop: false
    # CARMEN log to stream as robot1 (empty: the paper's two-robot scenario)
    log_path: ''
    # range noise of the scenario [m] and its seed
    noise_std: 0.0
    seed: 0
    # cell edge of ground_truth_map [m]
    ground_truth_resolution: 0.2
    # frame of the poses and the ground truth
    map_frame: 'map'
    # publish at most the first max_scans scans (0: all)
    max_scans: 0
    # start once every scan and pose topic has a subscriber, then wait start_delay [s]
    wait_for_subscribers: true
    start_delay: 1.0
