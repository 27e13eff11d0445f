"""A block of runs in lockstep: the batched path vectorised across runs.

The scalar loop (:func:`engagerl.kernels.scalar.run_agent`) computes one run at a time. Here each
thread advances up to ``LANES`` runs together, every learned quantity held as a row over the
runs (structure of arrays), so each phase of the step is a short loop over the lanes that
the compiler turns into vector instructions: the softmax, the exploration widths and the
grid draw of all lanes at once. The exponential is :func:`engagerl.kernels.vmath.vexp`, plain
arithmetic that vectorises, and the scalar loop takes its exponentials from it too; every
lane computes the scalar loop's operations in its order, so in float64 a run's numbers are
the scalar path's bit for bit (tests/test_kernel_lockstep.py).

Each lane draws from its run's own stream and computes exactly the same operations whatever
its neighbours, so a run's result does not depend on the block it falls in, the batch, the
chunk or the number of threads (the last block is padded with copies of its last run).

What makes the lane loops vector code (read from the compiler's vectorisation remarks and
the assembly): all of a block's numbers live in one array of rows of 16 floats, so the
compiler proves two rows apart without run-time checks (see ``ROW``); a lane loop holds no
branch (each case is computed and the lane's one selected); and for the TCDS shape (6
actions, 2 non-zero features) learning, the softmax and the action's selection are each one
lane loop with the actions written out, since a loop per action leaves loops too short to
pay for themselves (each costs its set-up and reloads; about 75 of them a step before).
Two patterns keep a lane loop scalar and are avoided: a table lookup by a lane's index
inside arithmetic (the task's H is looked up in a loop of its own, into a row, and the
engagement step reads the row), and a select between two loads (the compiler turns it into
a load from a selected address, and so does a chain of selects that starts from a load:
the learned action's sigma2_Q and output are taken by a chain of selects on registers that
starts from zero). Both were found in an instruction-level profile (perf on
the compiled block loop), 12 % and 15 % of float32's time; the chain from a load was
still 10 %.
The lanes whose grid weights spread past the nearest point (sigma off its floor) are drawn
together when there are at least SPREAD_MIN of them (:func:`spread_lanes`, for any block's
rows: the Kalman models' and the baselines' blocks call it too; :func:`_spread_draw`: each
side's points written out, so that the loop over the lanes is the only loop; grids of up
to SPREAD_GRID points), else lane by lane, as the scalar draw does (``grid.scan_grid``);
both after their exponentials were taken for all lanes, and both give the same draws.

Covered: the softmax models without KTD-Q (fixed, sigma2q, hybrid, meta, meta-2) on the
grid, with the task's engagement reward, up to MAX_A actions and MAX_F non-zero features;
the Kalman models (kalman-ql, kalman-uncertainty) on the same tasks by
:mod:`engagerl.kernels.lockstep.ktd`, on the same rows; the bandit baselines by
:mod:`engagerl.kernels.lockstep.bandits`; everything else runs on the scalar path.

float32 (``precision="float32"``, opt-in; the softmax models, not the Kalman ones): the
same loop body, compiled a second time with every lane quantity a float32 (the body takes
the dtype as an argument and sends every literal and constant through it; the helpers that
differ, :func:`vexp32` and the float32 grid draw, reward, width and uniform, are picked by
the type of their arguments with ``numba.extending.overload``, and with float64 arguments
are the float64 functions, so the float64 path is the same code and gives the same bits).
The uniforms come from the same SplitMix64 streams, the top 24 bits of each draw times
2^-24; the softmax subtracts the largest capped logit (float32's exp overflows past 88.7),
which gives float64's probabilities; a run's sums of engagement and reward are float64.
A lane whose grid weights spread draws its point by :func:`engagerl.kernels.grid.scan_grid`, the
scalar path's own, here in float32: each side's weights two at a time (two chains of
multiplications) and a bisection of their sums (up to 41 points weigh for a lane with sigma
near its largest, 17 % of lane-steps for ``meta`` at its tuned setting); the same
distribution as float64's, with float32's rounding. The runs are the float64 runs until
float32 rounding moves a draw across a boundary, and the statistics agree with float64's
within sampling error (docs/sweeps.md#float32, tests/test_float32.py).
"""
