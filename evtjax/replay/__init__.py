"""Real pushes: the MIT push dataset (Yu et al., IROS 2016) and a user's own recordings through
the voting rules and the simulator.

    dataset      readers (raw recordings, endpoint files), RealPushes in O, frames
    analysis     the MVT vote, the CoM-region update of one push, containment, EVT 2 over time
    report       `evtjax replay`'s report: the dict and its text
    sim_to_real  the real pushes replayed in the simulator
    metrics      NMSE per output and overall, bootstrap intervals, frames, the held-out split
    pushset      the non-corner pushes of several files pooled, and simulated together
    fit          the simulator's parameters fitted to training pushes
    learned      kNN, GP and hybrid baselines (scikit-learn, the [learn] extra)
    heldout      `evtjax replay --metrics`: every model scored on held-out pushes
    plots        its figure: predicted vs real, residuals against push angle and contact

Each module imports only the ones listed before it.
"""
