"""The NPS AUV II (Healey & Lienard 1993): parameters, the 6-DOF right-hand side in three
backends, trim."""
