"""dm_control tasks of the SSRL truck-pushing domain. Importing them needs no learner."""
