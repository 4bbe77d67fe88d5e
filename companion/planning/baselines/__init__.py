"""The paper's baselines (Section 4): A*-initialised SCA and the dynamic window approach."""
