# Host build of the firmware core: `make -C firmware/host` builds ./core_host.
CXX ?= g++
CXXFLAGS ?= -std=c++11 -O2 -Wall -Wextra -Werror -I../core
SRC = ../core/wire.cpp ../core/brain.cpp ../core/robot.cpp core_host.cpp
BUILD ?= ../build/host

$(BUILD)/core_host: $(SRC) $(wildcard ../core/*.h)
	mkdir -p $(BUILD)
	$(CXX) $(CXXFLAGS) -o $@ $(SRC) -lm

clean:
	rm -rf $(BUILD)
.PHONY: clean
