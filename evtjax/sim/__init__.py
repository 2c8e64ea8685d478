"""The simulation stage, its modules in the order they import one another:

compiled       compiled programs kept per signature, with their compile times
config         how a push runs (PushConfig, thresholds, the quasi-static settings) and the
               engine registry (ENGINES); no JAX, so the command line reads it cheaply
scene          the MJCF scene of an object (supports, pads, fingers)
engines        the MuJoCo rollouts: native (C, threaded) and MJX
outcome        the reductions of MuJoCo trajectories to push outcomes
quasistatic/   the quasi-static engine (supports, limit surface, contact, finger, jaw)
push           the recipe that strings them together: push and push_jaw on any engine
solver_study, engine_study
               the timestep and iteration study, and the engines compared push by push
"""
