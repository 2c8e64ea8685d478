"""Real pushes: the MIT push dataset (Yu et al., IROS 2016) through the voting rules.

    dataset      readers (raw recordings, endpoint files), RealPushes in O, frames
    analysis     the MVT vote, the CoM-region update of one push, containment, EVT 2 over time
    report       `evtjax replay`'s report: the dict and its text
    sim_to_real  the real pushes replayed in the simulator

Each module imports only the ones listed before it.
"""
