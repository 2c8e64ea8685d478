"""Pure translation with the modified ZMTEP (Sec. IV, Eq. 5 and 6).

    planner  two-edge-contact configurations, tolerance ranges, the stable set, one- or two-push
             plans (Eq. 5 and 6)
    execute  running plans with the two-finger pusher; Table I's errors

Each module imports only the one listed before it.
"""
