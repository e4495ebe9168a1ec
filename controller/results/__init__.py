# Results a person can look at: the paper's figures, the LP comparison, scaling, bus load, and their summary.
