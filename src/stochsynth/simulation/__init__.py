"""stochsynth.simulation"""
