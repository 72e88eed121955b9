"""Reports: the ablation table over the results store (`table`), its figures (`plots`) and the
published figures of the ARPS report printed beside it (`reference`).

May import `bench.core` and `bench.store`; never torch or the simulator.
"""
