"""The worker process of a partition (:mod:`cosim.parallel`): ``python -m cosim.partition_worker
FD MASTER_PID`` runs the partition's system as a :class:`cosim.Simulation` of its own and
answers the master's calls on the socket ``FD`` (:func:`cosim.worker_process.serve`) until
"close"; it dies with the master. A call's exception (a CosimError, Terminated, Ctrl-C
forwarded by the master as SIGINT) goes back to the master as it was raised."""

import sys


class _Partition:
    """The partition's simulation and the calls the master sends (each a method of this class)."""

    def __init__(self):
        self.sim = None
        self.states = {}

    def open(self, system, run, algorithm):
        from .simulation import Simulation

        self.sim = Simulation(system, run=run, algorithm=algorithm)
        return None

    def initialize(self):
        self.sim.initialize()
        return self.sim.time

    def advance_to(self, t):
        return self.sim.advance_to(t)

    def step(self):
        return self.sim.step()

    def get(self, path):
        return self.sim.get(path)

    def set(self, path, value):
        self.sim.set(path, value)

    def save_state(self):
        key = len(self.states) + 1
        self.states[key] = self.sim.save_state()
        return key

    def restore_state(self, key):
        self.sim.restore_state(self.states[key])

    def result(self):
        res = self.sim.result()
        return res.values, dict(res.stats)

    def close(self):
        if self.sim is not None:
            self.sim.close()

    def new_lines(self):
        return []


def serve(fd, master):
    """The worker's loop (spawned by ``python -m`` or forked: :func:`cosim.worker_process.start`)."""
    from .worker_process import serve as loop

    loop(fd, master, _Partition())


if __name__ == "__main__":
    serve(int(sys.argv[1]), int(sys.argv[2]))
