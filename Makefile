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

test:
	$(CARGO) test --all-targets -- --test-threads=1

bench: build
	$(BIN) bench --variant hnet --height 192 --width 640 --batch 2
