"""Studies over the offline loop: grids and draws of parameters, one run a task.

``sweep`` the study and its rows; ``sweep_cluster`` where it runs (a loopback TLS
cluster, or a scheduler reached safely); ``sweep_store`` the results folder (journal,
resume); ``sweep_report`` its tables and figures.
"""
