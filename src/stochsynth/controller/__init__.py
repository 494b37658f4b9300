"""stochsynth.controller"""
