# The real_laser profile: settings for a real 2-D laser at 0.1 m, on top of the declared
# defaults (config/paper.yaml lists them, docs/parameters.md explains them).
# `map-log` loads it unless told `--profile paper` (its --help says so), and
# `python3 -m imgp_mapping demo --log ...` hands it to the node; `stream` measured Intel at
# 10x, three robots and one on Freiburg 079 at 1x with exactly these settings (docs/results.md,
# "The lag counted from the scan's time").
# Start the mapper with
#   ros2 run imgp_mapping mapper --ros-args --params-file <share>/config/real_laser.yaml
# or launch with params_file:=<share>/config/real_laser.yaml.
mapper:
  ros__parameters:
    # 0.1 m cells: the held-out protocol of the real-log figures
    resolution: 0.1
    # experts' length-scale at most 0.3 m: every expert ends on this bound, which sets the
    # map's sharpness (0.932 at 0.3 m against 0.904 at 1 m on Intel, see the README);
    # 0.15 m matched the grid on dense Intel beams, at twice the cost per iteration
    max_length_scale: 0.3
    # every unit's Metropolis-Hastings step at once, vectorised; the proposal's cost does
    # not grow with the experts that overlap a unit
    sampler: 'parallel'
    proposal: 'lattice'
    # every third beam: a sixth of Intel's beams (with every second scan) kept the node
    # within 0.003 of the offline map at 10x real time
    beam_stride: 3
    # free segments stop 5 cm before the hit, and a returned beam's last 0.5 m is its own
    # free segment: one integral over the whole beam pins only its mean, and free space just
    # before a wall read as occupied as the wall (4% of the beams, seeds 0-2, with the
    # mixture below: Intel 0.9615 -> 0.9668, ACES 0.9117 -> 0.9229; docs/results.md)
    stop_short: 0.05
    end_piece_length: 0.5
    # beams without a return are dropped rather than taken as free to range_max
    no_return_range: 0.0
    # cells farther than 1 m from any beam stay unknown
    predict_margin: 1.0
    # admission after the stride: a beam joins the training set when its end point lands in
    # a 0.1 m cell holding fewer than 2 admitted ones, or its free segment crosses at least 3
    # cells no admitted segment crossed, so the training set grows with the area seen, not
    # with time (docs/results.md, "Admission": on the grid, Intel 0.9664 on 30% of the beams
    # and ACES 0.9730 on 61%, against 0.9759 and 0.9738 on all of them)
    admission: 'both'
    admission_cell: 0.1
    admission_hits: 2
    admission_crossings: 1
    admission_fresh_cells: 3
    # the local step sweeps at most 200 of the units near new data a step (those owed most
    # sweeps first) and 50 others at random: without a bound, data every step sweep the
    # last 15 batches, the whole map (docs/results.md, "Bounded local steps"); 50 rather
    # than 100 since the mixture's prediction re-solves every cell of a changed expert
    # (docs/results.md, "Restarts, moments and tiles")
    settle_units: 200
    background_units: 50
    # a new unit is owed 5 sweeps and an old one near new data 2, not 15 each: the owed
    # sweeps no longer outgrow what the steps pay (docs/results.md, "Lighter local steps")
    new_sweeps: 5
    nearby_sweeps: 2
    # a step trains at most 4 experts, those waiting longest first, and recomputes the
    # squashing's moments of at most 16 (the sweeps change ~180 a step on Freiburg); new
    # data restart the tiles within 0.5 m and reopen the rest of the gate's 3 m (the cells
    # 0.5-1 m away, where a 0.3 m length-scale still reaches, wait for their tile's turn); a
    # step predicts the tiles restarted plus up to 8 in all (each tile then settles on its
    # own maps). Freiburg at 1x, side by side: lag p95 in the last quarter 2.05 s -> 1.33 s
    # with 1 m (docs/results.md, "Restarts, moments and tiles"); 0.5 m rather than 1 m: three
    # robots' lag p95 0.3-2.8 s lower per quarter in two pairs, the same replayed Intel map
    # (docs/results.md, "The lag counted from the scan's time")
    train_experts: 4
    plsc_experts: 16
    restart_radius: 0.5
    predict_tiles: 8
    # a restarted tile that shows a map predicts at once only its cells within the radius, and
    # keeps the rest as shown until its turn comes (it counts as that share of the 8 tiles):
    # three robots on Freiburg at 1x, side by side, lag p95 per quarter 3.36/3.52/2.94/4.55 s
    # -> 2.39/1.96/1.85/2.52 s, prediction p50 halved (docs/results.md, "Restarting only the
    # cells new data reach")
    restart_cells: true
    # a step that takes new scans only integrates them and predicts the cells they restarted
    # (and publishes), the next one sweeps, trains and predicts the rest; of the cells only
    # new free segments reach, those that read below 0.2 wait for their tile's turn. Side by
    # side: three robots' lag p95 per quarter 4.68/4.87/4.97/4.42 s -> 2.98/3.76/2.43/3.19 s,
    # Intel at 10x 1.02/1.06/1.38/1.23 s -> 0.66/0.98/1.07/0.78 s at held-out AUC 0.9743
    # against 0.9717; replayed Intel ends on the same map with and without the kept cells
    # (0.9744) (docs/results.md, "Split steps")
    split_step: true
    keep_free_below: 0.2
    # the mixing turn in two halves, the sweep and then the training with the prediction, and
    # a scan that waits joins between them. Side by side: three robots' lag p95 per quarter
    # 3.08/2.75/2.44/2.11 s -> 2.28/2.19/1.70/1.66 s at held-out AUC 0.9690 against 0.9697
    # (and lower in three quarters of a second pair); Freiburg at 1x 1.32/1.23/1.73/2.11 s ->
    # 0.95/0.93/1.17/1.69 s at 0.9574 against 0.9587 (docs/results.md, "The mixing turn in
    # two halves")
    split_sweep: true
    # quadrature panels of 3 length-scales, not 2: a third fewer nodes on the free segments;
    # Intel offline 1.5x faster at held-out AUC 0.9592 against 0.9600
    quadrature_panel_length: 3.0
    # the experts' cross-covariances in float32 (distances from a centre near the points):
    # prediction 1.5x faster on Intel offline, the map within 1e-6 (docs/results.md)
    cross_precision: 'float32'
    # each cell is predicted by its experts mixed with the gate's weights, not by the median
    # of sampled maps: no speckles, no seams, and at 4% of the beams (seeds 0-2) Intel
    # 0.9615 against 0.9575, Brier 0.096 against 0.101 (docs/results.md, "Speckles and
    # seams"). Those below 0.4 of the cell's largest weight are left out (and every weight
    # lowered by as much): at 0.2 a cell of Intel mixed 4.1 experts on average and the
    # streamed step fell behind; at 0.4 it mixes 2.5, the expected calibration error falls
    # (Intel 0.096 -> 0.070, ACES 0.098 -> 0.085 at 4% of the beams, seeds 3-4, not the
    # reported ones) and the AUC by 0.001-0.004 (docs/results.md, "The mixture's online
    # cost"). At most 2 experts a cell (mixture_experts) was faster still but cost 0.007 of
    # AUC on Intel at this profile's density.
    prediction: 'mixture'
    mixture_threshold: 0.4
    # the squashing is fitted to the predictions at points along the free segments (as a map
    # is read), not to the segments' means: expected calibration error 0.108 -> 0.086 on
    # Intel and 0.154 -> 0.072 on ACES at 4% of the beams (docs/results.md)
    plsc_free: 'points'
    # the gate's length-scale 0.5 m, not the paper's 1 m: a beam is a unit and its gate location
    # spans its free segment, so at 1 m a point near the robot on Freiburg mixed 6.8 experts at
    # the start and 9.4 in the last quarter (tools/expert_census.py), each a solve; at 0.5 m
    # 3.6 and 4.2. Side by side on Freiburg at 1x, lag p95 lower in every quarter of two pairs
    # (4.30/1.78/1.96/2.15 s -> 2.88/1.37/1.45/1.66 s in the second), Intel at 10x lower in
    # three of four; held-out AUC -0.0033 and -0.0015 on Freiburg, +0.0019 on Intel; ACES
    # offline (seeds 0-2) AUC 0.9363 -> 0.9338, ECE 0.084 -> 0.063
    # (docs/results.md, "Experts that overlap, and the gate's phi")
    phi: 0.5
    # a later batch joins by the gate's draw, and the sweep that follows applies Eq. 17 once:
    # 5.1x less integration time at the same map (held-out AUC 0.9106 against 0.9117)
    join: 'gate'
