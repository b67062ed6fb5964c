"""Where to measure: information criteria, static placement, the candidate lattice, mobile
planners and the mission chain."""
