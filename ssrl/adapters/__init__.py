"""The truck task behind other RL libraries' interfaces, each an optional extra.

* `ssrl.adapters.gymnasium_env` (``pip install 'ssrl[gym]'``): `TruckFollowerEnv`, the
  Follower's seat with the PD Leader built in, and `TruckJointEnv`, both agents' 4-D action.
* `ssrl.adapters.pettingzoo_env` (``pip install 'ssrl[pettingzoo]'``): `TruckParallelEnv`, a
  two-agent ``ParallelEnv`` with agents ``leader`` and ``follower``.

Nothing here is imported with `ssrl`: each module imports its library when it is imported.
"""
