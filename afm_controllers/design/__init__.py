"""The control laws and their synthesis: PI (Section 5.1), H2 and H-infinity (Chapter 6).

``pi`` (5.1)-(5.7); ``robust`` the weighted design and ``_synth`` its slycot child;
``weights`` the weights and design plant as data; ``statespace`` the discrete recursion
with anti-windup a node runs; ``margins`` the sampled loop's margins and the
hysteresis's gain span.  Imports nothing of the other layers.
"""
