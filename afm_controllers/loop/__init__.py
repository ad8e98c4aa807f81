"""The offline engines of the closed loop (Figure 6.1) and the open loop (Chapter 7).

``loop`` steps the loop in Python, ``loop_kernel`` compiled whole (the same samples);
``open_loop`` the inverse experiment of Chapter 7; ``engine`` a closed-loop parameter
file's loop, built and run; ``metrics`` every figure of merit of a run.
"""
