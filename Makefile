# One-command set-up: every target creates .venv and installs stickjax (with dev/plot extras)
# when it is missing.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.stickjax-installed

.PHONY: demo test docs records-check test-default-codegen test-slow lint bench bench-fit bench-fit-lm bench-cmaes bench-replay calibrate calibrate-leg t7-phase t9b t8-variants loss-jumps profile-likelihood fit cv fit-shape stairs-vs-flat random-params random-params-numba remaining-failures remaining-failures-numba failure-stiffness step-budget compare sensitivity replay-recorded clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# Byte-compiled on every core after pip (pip compiles one file at a time: 55.7 s for the
	# install against 22.2 + 22.7 s this way on the 2-core machine, the same .pyc files). Not left
	# out: where PYTHONDONTWRITEBYTECODE is set (this machine) nothing imported later would be
	# cached, and every process would compile jax, scipy, numba ... again (10.1 s an import
	# instead of 4.5 s). A file compileall cannot compile is reported and does not stop the install.
	$(PY) -m pip install --quiet --no-compile -e '.[dev,plot,mjx]'
	$(PY) -m compileall -q -j 0 $(VENV)/lib || echo "stickjax: some installed files were not byte-compiled (above)"
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/stickjax simulate configs/fti_forward.toml --out results/fti_forward --overwrite
	$(VENV)/bin/stickjax simulate configs/fti_sideward.toml --out results/fti_sideward --overwrite
	# The three-joint leg (calibrated against T5-T7): Fig. 6 switch, sideward (Fig. 8 figure).
	$(VENV)/bin/stickjax simulate configs/leg_switch.toml --out results/leg_switch --overwrite
	$(VENV)/bin/stickjax simulate configs/leg_sideward.toml --out results/leg_sideward --overwrite
	# A short joint fit on the four recorded flat trial-legs (or, without the data, on a
	# labelled synthetic reference); `make fit` runs the full job, `make cv` its cross-validation.
	$(VENV)/bin/stickjax fit configs/fit_fti.toml --out results/fit_fti --overwrite --synthetic-if-missing \
		--set fit.n_starts=1 --set fit.steps=8 --set fit.screen_points=32 \
		--set 'fit.profile=["cpg.tau_h_max_ms"]' --set fit.profile_steps=4
	$(VENV)/bin/stickjax sweep configs/sweep_gapp.toml --out results/sweep_gapp --overwrite
	# Curve walking on the six-legged MJX body (Figs. 9-10, T8): turns A and B in one batch.
	$(VENV)/bin/stickjax replay configs/curve_walking.toml --out results/curve_walking --overwrite
	@echo "stickjax demo: done. Each job's results (summary.json, fit.json, sweep.csv, ...) are in its folder under results/; the figures:"
	@find results -name '*.png' | sort | sed 's/^/  /'

# pytest-xdist workers, one per core (-n auto), each test file on one worker (its module
# fixtures are made once), one JAX compilation cache on disk shared by the workers
# (tests/conftest.py), and the 15 slowest tests listed at the end.
test: $(STAMP)
	$(PY) -m pytest -q -n auto --dist loadfile --durations=15

# The documentation site (docs/, mkdocs.yml) into site/; installs the docs extra once.
DOCS_STAMP := $(VENV)/.stickjax-docs-installed
$(DOCS_STAMP): $(STAMP)
	$(PY) -m pip install --quiet -e '.[docs]'
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build
	@echo "stickjax: the documentation site is in site/ (open site/index.html)"

# Re-derive the committed records' summaries from their inputs; list records that name no
# commit or are older than the library code (studies/records_check.py).
records-check: $(STAMP)
	$(PY) studies/records_check.py

# the suite with XLA's default CPU code generator everywhere (make test compiles with the older,
# faster-compiling one: tests/conftest.py, benchmarks/README.md)
test-default-codegen: $(STAMP)
	STICKJAX_TEST_CODEGEN=default $(PY) -m pytest -q -n auto --dist loadfile --durations=15

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

lint: $(STAMP)
	$(VENV)/bin/ruff check stickjax studies tests benchmarks
	$(VENV)/bin/ruff format --check stickjax studies tests benchmarks
	$(VENV)/bin/pyright

bench: $(STAMP)
	$(PY) benchmarks/solvers.py --out benchmarks/results/solvers_cpu.json
	$(PY) benchmarks/leg.py --out benchmarks/results/leg_cpu.json --skip-implicit
	$(PY) benchmarks/cvode_compare.py --out benchmarks/results/cvode_cpu.json
	$(PY) benchmarks/flat_state.py --n 1,16 --out benchmarks/results/flat_state_cpu.json
	$(PY) benchmarks/unrolled_tsit5.py --n 1,16 --out benchmarks/results/unrolled_tsit5_cpu.json

bench-fit: $(STAMP)
	$(PY) benchmarks/fit_sweep.py --out benchmarks/results/fit_sweep_cpu.json

# Gradient fit against CMA-ES (nevergrad) on the joint fit's loss (2 x 4 min); installs nevergrad.
bench-fit-lm: $(STAMP)
	$(PY) benchmarks/fit_lm.py --out benchmarks/results/fit_lm_cpu.json

bench-cmaes: $(STAMP)
	$(PY) -m pip install --quiet 'nevergrad>=1.0'
	$(PY) benchmarks/cmaes_vs_gradient.py

bench-replay: $(STAMP)
	$(PY) benchmarks/replay.py --out benchmarks/results/replay_cpu.json

# T7: alpha0 against the sideward command's phase and delay (about 2 minutes).
t7-phase: $(STAMP)
	$(PY) studies/t7_alpha0_phase.py

# Issue 32: the fit loss scanned along steepest descent from the LM end point, with the
# motoneuron spike counts (studies/results/loss_jumps.json and .png; needs the recorded data).
loss-jumps: $(STAMP)
	$(PY) studies/loss_jumps.py

# Profile likelihoods of the default fit, every point re-optimised by its least squares (about
# 16 minutes on 2 cores; needs the recorded data): studies/results/profile_likelihood.json, .png.
profile-likelihood: $(STAMP)
	$(PY) studies/profile_likelihood.py --steps 25

# T9b: fit-loss gradients on the fit horizon against finite differences (about 3 minutes).
t9b: $(STAMP)
	$(PY) studies/t9b_fit_horizon_gradients.py

# T8 on body variants of the replay (docs/replay.md; about 3 minutes).
t8-variants: $(STAMP)
	$(PY) studies/t8_body_variants.py

# Fault campaign: 1000 random FE and 200 random leg parameter sets through sweep; failure
# rates and reasons (studies/results/random_parameters*.json).
random-params: $(STAMP)
	$(PY) studies/random_parameters.py
	$(PY) studies/random_parameters.py --system leg --n 200 --t-end-ms 2000 --max-steps 40000 --chunk 40

# The same campaign with the explicit passes through the numba backend (*_numba.json).
random-params-numba: $(STAMP)
	$(PY) studies/random_parameters.py --backend numba
	$(PY) studies/random_parameters.py --backend numba --system leg --n 200 --t-end-ms 2000 --max-steps 40000 --chunk 40

# The sets that random-params leaves failed, rerun with each solver at 10x its budget: fast or stiff.
remaining-failures: $(STAMP)
	$(PY) studies/remaining_failures.py
	$(PY) studies/remaining_failures.py --system leg

remaining-failures-numba: $(STAMP)
	$(PY) studies/remaining_failures_numba.py --system leg

# How stiff the leg's remaining failures are where they get stuck (after remaining-failures-numba).
failure-stiffness: $(STAMP)
	$(PY) studies/failure_stiffness.py

# Where the sets random-params leaves failed spend their steps (Tsit5 at the campaign's budget).
step-budget: $(STAMP)
	$(PY) studies/step_budget.py

# Replay of a recorded six-leg trial on the animal's body, with the chosen grip (needs ../shared/data
# or STICKJAX_DATA).
replay-recorded: $(STAMP)
	$(VENV)/bin/stickjax replay configs/replay_recorded.toml --out results/replay_recorded

# The FE system's CPG against T3/T4 (about 5 min on 2 CPU cores); writes configs/params/fe.toml
# and studies/results/calibrate_fe.json. At today's code both calibrations end elsewhere than the
# committed ones (made at 1ddf4b3 and d39855d, docs/model.md): rerunning them moves every fit and
# target record downstream. `--dry-run` writes nothing.
calibrate: $(STAMP)
	$(PY) studies/calibrate_fe.py

# The leg's reconstructed coupling against T5-T7 (about 10 min on 2 CPU cores); writes
# configs/params/leg.toml and studies/results/calibrate_leg.json.
calibrate-leg: $(STAMP)
	$(PY) studies/calibrate_leg.py

# The joint fit to the four recorded flat trial-legs (about 50 min on 2 CPU cores: 17 min
# fitting on the numba backend, 2 min Laplace, 29 min profile likelihoods); needs
# ../shared/data or STICKJAX_DATA. Its record is studies/results/fit_fti (tests/test_t10.py).
fit: $(STAMP)
	$(VENV)/bin/stickjax fit configs/fit_fti.toml --out studies/results/fit_fti --overwrite

# Leave-one-trial-out cross-validation of that fit (T10; four fits, about 50 min on 2 CPU
# cores, or one fit's time with --workers 4 on 4+ cores). Record: studies/results/cv_fti.
cv: $(STAMP)
	$(VENV)/bin/stickjax fit configs/fit_fti.toml --cv --workers $${WORKERS:-1} --out studies/results/cv_fti --overwrite

# Issue 33: the model variants (studies/model_comparison.py VARIANTS) cross-validated on the four
# flat trial-legs and fitted in sample; the committed table used a cheaper fit per fold (its
# cv_sets). Record: studies/results/model_comparison/comparison.json and .png.
compare: $(STAMP)
	$(PY) studies/model_comparison.py --workers $${WORKERS:-2} \
		--set fit.n_starts=2 --set fit.screen_points=64 --set fit.steps=25 --set fit.uncertainty=false

# The waveform-shape variant (muscle tau, spring switching rate, CPG tau_h slope freed).
fit-shape: $(STAMP)
	$(VENV)/bin/stickjax fit configs/fit_fti_shape.toml --out studies/results/fit_fti_shape --overwrite

# Do the stair trials share the flat trials' mechanics? Compares the committed flat-only,
# stairs-only and all-trials fit records (a likelihood-ratio statistic; docs/fitting.md).
stairs-vs-flat: $(STAMP)
	$(PY) studies/stairs_vs_flat.py

sensitivity: $(STAMP)
	$(VENV)/bin/stickjax sensitivity configs/fti_forward.toml --out studies/results/sensitivity_fe --overwrite --no-progress
	$(VENV)/bin/stickjax sensitivity configs/leg_sideward.toml --out studies/results/sensitivity_leg --overwrite --no-progress

clean:
	rm -rf results .pytest_cache
