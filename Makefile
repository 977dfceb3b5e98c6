# The two commands a newcomer needs: `make demo` (the main job) and `make test`.
CARGO := scripts/cargo.sh
BIN := target/debug/hnet

.PHONY: build demo test params bench clean-runs

build:
	$(CARGO) build --bins

demo: build
	$(BIN) demo

params: build
	$(BIN) params

# Formatting and lints first (fast to fail), then the suite. One test thread: several tests compare
# numbers from `tch::manual_seed`, which seeds libtorch's one process-wide generator.
test:
	cargo fmt --check
	$(CARGO) clippy --all-targets -- -D warnings
	$(CARGO) test --all-targets -- --test-threads=1

bench: build
	$(BIN) bench --variant hnet --height 192 --width 640 --batch 2
