"""The feeder's physics, free of any transport: MATPOWER cases read into a radial network (cases,
network), its exact batched power flow (sweep) and the Pyomo/Ipopt AC OPF (opf), the operating limits
both check (limits), and the substation power change g_t and g_i,t of the EVs (power_change)."""
