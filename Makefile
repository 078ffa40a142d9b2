# dels3d: `make demo` runs the main job, `make test` runs ruff + pytest. Both set up first.
SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
VENV := .venv
PY := $(VENV)/bin/python
PYTHON ?= python3.11
APT_PACKAGES := libusb-1.0-0 libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 cmake g++ make iproute2
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)
export CMAKE_PREFIX_PATH := $(CURDIR)/$(VENV)
export PIP_DISABLE_PIP_VERSION_CHECK := 1

.PHONY: setup demo test test-unit test-graph test-tools lint train docs colcon-check clean
setup: $(VENV)/.stamp-layout $(VENV)/.stamp-npm $(VENV)/.stamp-browser $(if $(filter 1,$(GPU)),$(VENV)/.stamp-gpu)

# GPU=1: torch from PyTorch's CUDA index instead of the CPU build, the version constraints.txt pins (the nodes,
# eval and train then run on `--device auto`'s CUDA). Not run on this machine kind (no GPU).
TORCH_CUDA_INDEX ?= https://download.pytorch.org/whl/cu128
$(VENV)/.stamp-gpu: $(VENV)/.stamp-pip
	@echo "pip: torch from $(TORCH_CUDA_INDEX) (CUDA)"
	@$(PY) -m pip install -q --index-url $(TORCH_CUDA_INDEX) "$$(grep '^torch==' constraints.txt)"
	@$(PY) -c 'import torch; print("torch", torch.__version__, "CUDA", torch.cuda.is_available())'
	@touch $@

# Debian packages: installed only when one is missing, so a set-up machine skips apt entirely.
$(VENV)/.stamp-apt: Makefile
	@missing=$$(for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ]; then echo "apt: installing $$missing"; \
	  SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); $$SUDO apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; fi
	@[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	@touch $@

# Byte-compiled on both cores after the install: pip compiles on one (70 of its 175 s here). The .pyc files must
# be there: with PYTHONDONTWRITEBYTECODE (set on these machines) every process would compile torch again
# (7 s an import instead of 2). -qq: a few third-party files are Python 2 (test data), which pip skips too.
$(VENV)/.stamp-pip: $(VENV)/.stamp-apt requirements.txt constraints.txt
	@echo "pip: installing requirements.txt pinned by constraints.txt into $(VENV)"
	@$(PY) -m pip install -q --no-compile -c constraints.txt -r requirements.txt 2>&1 | { grep -v 'is ignored: it is neither' || true; }
	@$(PY) -m compileall -qq -j 2 "$$($(PY) -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')" || true
	@touch $@

# The ROS msgs wheels' cmake exports name the wheel build host's Python; repoint them to ours.
MSG_PACKAGES := dels3d_msgs vendor/tf2_msgs
MSG_SOURCES := $(foreach p,$(MSG_PACKAGES),$(wildcard $(p)/msg/*.msg $(p)/srv/*.srv) $(p)/CMakeLists.txt $(p)/package.xml)
$(VENV)/.stamp-msgs: $(VENV)/.stamp-pip $(MSG_SOURCES)
	@pyinc=$$($(PY) -c 'import sysconfig; print(sysconfig.get_paths()["include"])'); \
	npinc=$$($(PY) -c 'import numpy; print(numpy.get_include())'); \
	{ grep -rlZ --include='*.cmake' /opt/python/cp311-cp311 $(VENV)/share || true; } | xargs -0 -r sed -i \
	  -e "s#/opt/python/cp311-cp311/include/python3.11#$$pyinc#g" \
	  -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#$$npinc#g"
	@mkdir -p build
	@for pkg in $(MSG_PACKAGES); do name=$$(basename $$pkg); \
	  echo "cmake: building $$name into $(VENV) (log: build/$$name.log)"; \
	  cmake -S $$pkg -B build/$$name -DCMAKE_INSTALL_PREFIX=$(CURDIR)/$(VENV) \
	    -DPython3_EXECUTABLE=$(CURDIR)/$(PY) -DBUILD_TESTING=OFF > build/$$name.log 2>&1 \
	    || { cat build/$$name.log; exit 1; }; \
	  cmake --build build/$$name -j2 >> build/$$name.log 2>&1 || { tail -50 build/$$name.log; exit 1; }; \
	  cmake --install build/$$name >> build/$$name.log 2>&1; \
	done
	@touch $@

$(VENV)/.stamp-package: $(VENV)/.stamp-msgs setup.py setup.cfg
	@$(PY) -m pip install -q --no-deps --no-build-isolation -e . 2>&1 | { grep -v 'is ignored: it is neither' || true; }
	@$(PY) -m compileall -qq -j 2 dels3d_ros test     # each node process would compile them (0.4 s a start)
	@touch $@

# Where `ros2 run dels3d_ros <exe>` looks: the ament index marker and <prefix>/lib/dels3d_ros/<exe>.
# (An editable pip install does not install setup.py's data_files, so they are linked here.)
$(VENV)/.stamp-layout: $(VENV)/.stamp-package package.xml setup.py
	@share=$(VENV)/share; mkdir -p $$share/ament_index/resource_index/packages $$share/dels3d_ros $(VENV)/lib/dels3d_ros
	@touch $(VENV)/share/ament_index/resource_index/packages/dels3d_ros
	@ln -sfn $(CURDIR)/package.xml $(VENV)/share/dels3d_ros/package.xml
	@ln -sfn $(CURDIR)/params $(VENV)/share/dels3d_ros/params
	@# wrappers of their own: a console script in bin/ may be shadowed by another package's (dash ships "renderer")
	@rm -f $(VENV)/lib/dels3d_ros/*
	@$(PY) -c "import os, sys; from importlib.metadata import entry_points; \
	  d = sys.argv[1]; \
	  [(open(f'{d}/{x.name}', 'w').write(f'#!{sys.executable}\nimport sys\nfrom {x.module} import {x.attr}\nsys.exit({x.attr}())\n'), \
	    os.chmod(f'{d}/{x.name}', 0o755)) \
	   for x in entry_points(group='console_scripts') \
	   if x.dist.name == 'dels3d_ros' and x.value.startswith('dels3d_ros.nodes.')]" $(VENV)/lib/dels3d_ros
	@touch $@
	@echo "setup done: $(VENV) (activate with: source $(VENV)/bin/activate; export AMENT_PREFIX_PATH=$$PWD/$(VENV))"

# Foxglove's own client libraries (npm), for the live view's client test; without Node.js that test is skipped.
FOXGLOVE_CLIENT := test/foxglove_client
$(VENV)/.stamp-npm: $(VENV)/.stamp-apt $(FOXGLOVE_CLIENT)/package-lock.json
	@if command -v npm >/dev/null; then echo "npm: installing $(FOXGLOVE_CLIENT)'s packages"; \
	  npm ci --prefix $(FOXGLOVE_CLIENT) --no-audit --no-fund --loglevel=error >/dev/null; \
	else echo "npm: not found; the Foxglove client test will be skipped (apt-get install nodejs npm)"; fi
	@touch $@

# Debian's chromium (about 15 s here), for the test that renders the demo's report; skipped where it cannot be.
$(VENV)/.stamp-browser: $(VENV)/.stamp-apt
	@if ! command -v chromium >/dev/null; then echo "apt: installing chromium (to render the report in a test)"; \
	  SUDO=$$([ "$$(id -u)" = 0 ] || echo sudo); install="$$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install \
	    -y -qq --no-install-recommends chromium"; $$install >/dev/null 2>&1 || { $$SUDO apt-get update -qq && \
	    $$install >/dev/null 2>&1; } || echo "apt: no chromium; the report test will be skipped"; fi
	@touch $@

demo: setup
	$(VENV)/bin/dels3d demo --params params/stack_align.yaml

# The shipped weights, from scratch on SynthTown small (the README says how long each step takes here).
TRAIN_DATA := data/synthtown-small
DELS3D := $(VENV)/bin/dels3d
ALL_MODELS := pose_cnn pose_cnn_correlation pose_cnn_no_semantic posenet pose_gru pose_gru_no_odometry pose_gru_no_cnn segnet segnet_gt segnet_pose_cnn \
  segnet_pose_rnn lraspp pose_gru_align pose_gru_align_no_odometry
train: setup
	$(DELS3D) synth --preset small --out $(TRAIN_DATA)
	$(DELS3D) synth --preset small --seed 3 --out data/synthtown-small-seed3
# what the graph runs: `train chain` into the package, the GRU's variances calibrated on a town neither network
# trained on (`dels3d train chain ... --dry-run` prints its commands)
	$(DELS3D) train chain --dataset $(TRAIN_DATA) --out dels3d_ros/weights --work data/train \
	  --calibrate-on data/synthtown-small-seed3 --no-tables
# the paper's baselines and the other rows of Table 1 and Table 2
	$(DELS3D) train pose-gru $(TRAIN_DATA) --variant no-cnn
	$(DELS3D) train pose-cnn $(TRAIN_DATA) --variant no-semantic --steps 3000 --validate-every 500
	$(DELS3D) train pose-cnn $(TRAIN_DATA) --variant posenet --steps 1500 --validate-every 500
	$(DELS3D) train pose-cnn $(TRAIN_DATA) --architecture correlation --steps 10000 --validate-every 1000
	$(DELS3D) train segnet $(TRAIN_DATA) --prior gt --steps 1500
	$(DELS3D) train segnet $(TRAIN_DATA) --prior pose-cnn --steps 1500
	$(DELS3D) train lraspp $(TRAIN_DATA) --steps 4500
	$(DELS3D) train ship --models pose_gru_no_cnn segnet_gt segnet_pose_cnn
# the GRUs over the alignment's poses (params/stack_align.yaml), measured on the train drives with the pose CNN and
# segment CNN just shipped; the two share one cache of measured drives
	$(DELS3D) train pose-gru $(TRAIN_DATA) --variant align --pose-cnn dels3d_ros/weights/pose_cnn.safetensors \
	  --simulations 6 --steps 1500 --name pose_gru_align_no_odometry --out data/train/pose_gru_align_no_odometry \
	  --sequence-cache data/train/align_sequences
	$(DELS3D) train pose-gru $(TRAIN_DATA) --variant align --pose-cnn dels3d_ros/weights/pose_cnn.safetensors \
	  --simulations 6 --steps 2000 --odometry --without-odometry pose_gru_align_no_odometry.safetensors \
	  --sequence-cache data/train/align_sequences
	$(DELS3D) train ship --models pose_gru_align pose_gru_align_no_odometry
	$(DELS3D) train calibrate data/synthtown-small-seed3 --weights dels3d_ros/weights --gru pose_gru_align \
	  --simulations 10
# every model, the 5-7 MB baselines too, in data/weights (`eval pose --weights data/weights`), calibrated alike
	$(DELS3D) train ship --models $(ALL_MODELS) --to data/weights
	cp dels3d_ros/weights/pose_gru.json dels3d_ros/weights/pose_gru_align.json data/weights/

# The docs site (docs/, Sphinx + MyST) into build/docs; a warning (a broken link, a missing page or image) fails.
docs: setup
	$(PY) docs/generate_reference.py --check
	$(VENV)/bin/sphinx-build -q -W --keep-going -b html docs build/docs
	@echo "docs: build/docs/index.html"

lint: setup
	$(VENV)/bin/ruff check .

# Three workers (pytest-xdist) on the 2 cores, each test file on one of them (a module's fixtures are made once):
# a fifth of the suite's time waits on DDS and replays, which a third worker fills (pytest 588 s against 664 s
# with two, fresh clones on one host); TEST_WORKERS=0 runs the suite in this process.
TEST_WORKERS ?= 3
test: lint
	$(VENV)/bin/pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=15

# The tests by kind (markers, test/conftest.py): unit (no process, no DDS: before a push), graph (real nodes
# over DDS), tools (the CLI and other processes). `make test` runs them all.
test-unit test-graph test-tools: test-%: setup
	$(VENV)/bin/pytest -q -n $(TEST_WORKERS) --dist loadfile -m $*

# colcon build of this repo (both packages) with the venv as underlay, as on a full ROS 2 install.
colcon-check: setup
	source $(VENV)/bin/activate && rm -rf build/colcon install log && \
	  colcon build --base-paths . dels3d_msgs --build-base build/colcon --install-base install \
	    --cmake-args -DBUILD_TESTING=OFF && \
	  test -x install/dels3d_ros/lib/dels3d_ros/map_server && echo "colcon: ok"

clean:
	rm -rf $(VENV) build install log
