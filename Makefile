# contactdamage: set-up, demo, tests, studies.
# `make setup` installs the Debian packages (needs root, as on the project machines) and
# a virtual environment that sees them; every other target depends on it.

SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
# libopenblas0-serial: Debian's BLAS alternatives then hand OpenBLAS to PETSc and MUMPS
# instead of the reference BLAS (no code change; benchmarks/results/blas.md). The serial
# build: under mpirun the ranks already use the cores.
APT_PACKAGES := python3-dolfinx python3-petsc4py python3-mpi4py python3-gmsh python3-meshio \
	python3-numpy python3-scipy python3-matplotlib python3-pytest python3-venv python3-h5py \
	python3-setuptools python3-pip openmpi-bin libopenblas0-serial
# What the tests need besides: ParaView opens a result as a user's would (about 440 MB;
# make demo does not need it), under an X server of its own.
TEST_APT_PACKAGES := python3-paraview xvfb xauth
export OMPI_ALLOW_RUN_AS_ROOT := 1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM := 1
export OMPI_MCA_rmaps_base_oversubscribe := 1
export PRTE_MCA_rmaps_default_mapping_policy := :oversubscribe
MPIRUN := mpirun -n 2
PYTEST := $(PY) -m pytest -q -p no:cacheprovider --color=no

.PHONY: setup apt apt-test demo demos test test-serial test-mpi test-trixie lint studies bench stability peers peer-venv clean

setup: $(VENV)/.installed

apt:
	@missing=$$(for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
		echo "installing Debian packages:" $$missing; \
		apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q $$missing; \
	fi

apt-test:
	@missing=$$(for p in $(TEST_APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then \
		echo "installing Debian packages for the tests:" $$missing; \
		apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q \
			--no-install-recommends $$missing; \
	fi

$(VENV)/.installed: pyproject.toml | apt
	/usr/bin/python3 -m venv --system-site-packages $(VENV)
	$(PY) -m pip install -q --no-build-isolation -e .
	$(PY) -c "import contactdamage, dolfinx; print('contactdamage ready with dolfinx', dolfinx.__version__)"
	touch $@

demo: setup
	$(PY) demos/friction_sweep.py --out results/friction_sweep

# Every demo, refreshing the tables and figures under docs/results/ (tens of minutes).
demos: setup
	$(PY) demos/block_compression.py --out results --table docs/results
	$(PY) demos/friction_sweep.py --out results/friction_sweep --table docs/results
	$(PY) demos/brazilian.py --out results/brazilian --table docs/results
	$(PY) demos/mindlin.py --fine-size 2.5e-4 --table docs/results/mindlin
	$(PY) demos/mindlin.py --rigid --frictionless-normal-stage --approach 4.5e-4 --shift 1.7e-4 \
		--fine-size 2.5e-4 --table docs/results/mindlin_rigid
	$(PY) demos/hertz.py
	$(PY) demos/model_economy.py --table docs/results
	$(PY) demos/alignment_probe.py --table docs/results
	$(PY) demos/objectivity.py --table docs/results
	$(PY) demos/mesh_alignment.py --table docs/results
	$(PY) demos/refinement.py --table docs/results

test: test-serial test-mpi

test-serial: setup apt-test
	$(PYTEST)

test-mpi: setup
	$(MPIRUN) $(PYTEST) -m "not slow and not serial"

# The same `make test` on Debian 13 (DOLFINx 0.9.0), in a root built by debootstrap in
# .trixie/ (kept; TRIXIE_ROOT chooses another folder); the second leg of .ci/run.
test-trixie:
	bash .ci/trixie

lint: setup
	@test -x $(VENV)/bin/ruff || $(PY) -m pip install -q --ignore-installed ruff
	$(VENV)/bin/ruff check contactdamage demos tests benchmarks

studies: setup
	$(PY) demos/objectivity.py --table docs/results
	$(PY) demos/mesh_alignment.py --table docs/results
	$(PY) demos/refinement.py --table docs/results
	$(PY) demos/hertz.py --refinement --table docs/results
	$(PYTEST) -m slow || [ $$? -eq 5 ]  # exit 5: no slow test collected

bench: setup
	$(PY) benchmarks/run.py
	$(PY) benchmarks/output_cost.py
	$(PY) benchmarks/blas.py
	$(PY) benchmarks/newton_cost.py
	$(PY) benchmarks/glue.py
	$(PY) benchmarks/linear_solvers.py
	$(PY) benchmarks/pareto_hertz.py
	$(PY) benchmarks/pareto_hertz.py --scene hertz_block
	$(PY) benchmarks/pareto_notched_bar.py
	$(PY) benchmarks/pareto_mindlin.py
	$(PY) benchmarks/pareto_brazilian.py
	$(PY) benchmarks/integral_memory.py  # the committed table also ran --baseline (a worktree of 0806345)
	$(PY) benchmarks/scaling.py --solvers MUMPS MUMPS-refactor BoomerAMG-defaults  # 45 minutes
	$(PY) benchmarks/scaling.py --solvers MUMPS BoomerAMG --name scaling_amg  # 25 minutes
	$(PY) benchmarks/scaling.py --sizes 8e-6 --ranks 2 --solvers MUMPS BoomerAMG \
		--name scaling_amg_large  # 2.8e6 dofs: 20 minutes, 16 GB
	$(PY) benchmarks/scaling.py --scene frictional --sizes 0.0045 0.0017 --ranks 2 \
		--solvers MUMPS BoomerAMG --name scaling_amg_damage  # 8e5 dofs, damaging: 8 minutes

# Akantu 5.0.7 side by side on its Hertz meshes (benchmarks/results/peer_hertz.*, about
# 8 minutes), then on the Hertz Pareto chart. The peer runs in a venv of its own
# (PEER_VENV, or .peer-venv made here from PyPI), never as a dependency; its scripts are
# the peers' (CD_PEERS, default ../shared/peers).
PEER_VENV ?= .peer-venv
peer-venv:
	[ -x $(PEER_VENV)/bin/python ] && $(PEER_VENV)/bin/python -c "import akantu" 2>/dev/null \
		|| { /usr/bin/python3 -m venv $(PEER_VENV) && \
		     $(PEER_VENV)/bin/pip install -q akantu==5.0.7.post1 numpy; }

peers: setup peer-venv
	PEER_VENV=$(PEER_VENV) $(PY) benchmarks/peer_hertz.py
	$(PY) benchmarks/pareto_hertz.py --peer-json benchmarks/results/peer_hertz.json

# Where each method fails (docs/results/stability.*; about 20 minutes).
stability: setup
	$(PY) benchmarks/stability.py

clean:
	rm -rf results .pytest_cache
