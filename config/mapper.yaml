# Defaults of the mapper node (imgp_mapping/nodes/mapper.py declares each with its range).
# The paper (Kim & Kim 2011, Section 4.2): alpha = 5, phi = 1 m, 30 iterations at most;
# hyperparameter initialisation and bounds are the IMGPConfig defaults.
# Read-only parameters take effect at start-up; the others may change at run time.
mapper:
  ros__parameters:
    # robot namespaces; each has <ns>/scan and <ns>/pose
    robots: ['robot1', 'robot2']
    # scan topic name relative to each robot namespace
    scan_topic: 'scan'
    # laser pose topic name relative to each robot namespace
    pose_topic: 'pose'
    # frame_id of the published grids (dynamic)
    map_frame: 'map'
    # 'imgp' (OM_IMGP mixture of GP experts) or 'ogm' (log-odds grid)
    backend: 'imgp'
    # grid cell edge [m] [0.005, 10]
    resolution: 0.2
    # [xmin, ymin, xmax, ymax] covered by the grid [m]; all zeros: grow with the data
    bounds: [0.0, 0.0, 0.0, 0.0]
    # free border around the observations when growing [m] [0, 100]
    grow_margin: 1.0
    # largest grid allowed [cells] [1, 1e+08]
    max_cells: 4000000
    # free segment of a returned beam stops this far before the hit [m] [0, 10]
    stop_short: 0.1
    # free segments: 'integral' (label -length) or 'mean'
    segment_form: 'integral'
    # Dirichlet-process concentration (Eq. 14) [1e-06, 1e+06]
    alpha: 5.0
    # gating length-scale (Eq. 15) [m] [0.001, 1000]
    phi: 1.0
    # Clenshaw-Curtis panel length of the integral kernels, in length-scales (Eq. 7) [0.05, 100]
    quadrature_panel_length: 2.0
    # Clenshaw-Curtis nodes per panel [2, 1023]
    quadrature_panel_nodes: 5
    # split free segments into pieces no longer than this [m] (an extension); 0: one segment per
    # beam, the paper's model [0, 10000]
    max_segment_length: 0.0
    # indicator updates: 'gibbs' (Eq. 17 over every candidate expert), 'metropolis' (one expert
    # proposed by the gate; cheaper) or 'parallel' (that step for all units at once, vectorised)
    sampler: 'metropolis'
    # how 'parallel' draws from the gate: 'shares' (every nearby expert's share) or 'lattice' (one
    # draw through the summed field; cheaper where experts overlap)
    proposal: 'shares'
    # share of the units an iteration updates, at random (new units always); 1: all [1e-06, 1]
    sweep_fraction: 1.0
    # expert training per iteration: 'all' or 'changed' (experts whose data changed)
    learn: 'all'
    # upper bound of the experts' length-scale [m] (map-log uses 0.3 on real logs at 0.1 m) [0.001,
    # 1000]
    max_length_scale: 1.0
    # 'median' (sampled test indicators, Alg. 1 line 8) or 'mixture' (gate-weighted)
    prediction: 'median'
    # iterations after new data before maps enter the median [0, 1000]
    burn_in: 5
    # most maps in the element-wise median (Alg. 1 line 10) [1, 1000]
    median_window: 30
    # fewest maps in the median before it may count as converged [1, 1000]
    min_samples: 5
    # convergence: mean absolute change of the median map [0, 1]
    tolerance: 0.002
    # iterations without new data before the map counts as converged (Alg. 1 line 11) [1, 100000]
    max_iterations: 30
    # buffered scans join the map once the oldest has waited this long [s]; a burst then joins as
    # one batch [0, 3600]
    integration_delay: 0.0
    # predict only cells within this distance of a cell a beam touched [m], the others unknown (as
    # map-log --predict-margin); negative: all cells [-1, 1000]
    predict_margin: -1.0
    # seed of the Gibbs sampler [0, 2.14748e+09]
    seed: 0
    # seconds between the starts of two iterations [0, 3600] (dynamic)
    iteration_period: 0.2
    # largest gap between a scan and the poses it is interpolated from [s] [0, 60] (dynamic)
    pose_tolerance: 0.05
    # how long a scan waits for its pose before it is dropped [s] [0, 600] (dynamic)
    pose_wait: 2.0
    # keep every beam_stride-th beam of a scan [1, 10000] (dynamic)
    beam_stride: 1
    # free length of a +inf (no return) reading [m]; 0: drop such beams (as map-log
    # --no-return-range 0); negative: the range_max of the scan [-1, 10000] (dynamic)
    no_return_range: -1.0
    # scans with more beams are dropped as malformed [1, 1e+07] (dynamic)
    max_beams: 20000
    # cells whose variance is at least this are published as -1 [0, 1e+06] (dynamic)
    unknown_variance: 0.9
    # variance shown as 100 in map_variance and white in the variance PGM [1e-09, 1e+06] (dynamic)
    variance_scale: 1.0
    # path stem of ~/save_map (.yaml, .pgm, _variance.pgm, .npz) (dynamic)
    map_save_path: 'map'
