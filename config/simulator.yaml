# Defaults of the scan-simulator node (imgp_mapping/nodes/simulator.py).
simulator:
  ros__parameters:
    # scans published per second (when time_scale is 0)
    rate: 10.0
    # pace a log by its timestamps this many times faster than real time (0: use rate)
    time_scale: 0.0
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
    # log scan index ranges left out, e.g. '394-433,864-903' (0-based, inclusive; map-log's
    # --exclude plus held-out blocks)
    exclude: ''
    # publish every k-th log scan left after exclude (map-log's --scan-stride)
    scan_stride: 1
    # beam angles of a log: 'half_open' (-pi/2 + i pi/n, as map-log) or 'closed'
    angles: 'half_open'
    # range_min of log scans [m] (map-log's --range-min)
    range_min: 0.05
    # publish at most the first max_scans scans (0: all)
    max_scans: 0
    # start once every scan and pose topic has a subscriber, then wait start_delay [s]
    wait_for_subscribers: true
    start_delay: 1.0
    # with wait_for_subscribers, the subscribers each scan and pose topic needs first
    min_subscribers: 1
