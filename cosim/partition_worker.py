"""The worker process of a partition (:mod:`cosim.parallel`): ``python -m cosim.partition_worker
FD MASTER_PID`` runs the partition's system as a :class:`cosim.Simulation` of its own and
answers the master's calls on the socket ``FD`` (:func:`cosim.worker_process.serve`) until
"close"; it dies with the master. The loop and the calls are :func:`cosim.parallel.serve`'s (a
forked worker runs the same without this module). A call's exception (a CosimError, Terminated, Ctrl-C
forwarded by the master as SIGINT) goes back to the master as it was raised."""

import sys


if __name__ == "__main__":
    from .parallel import serve
    from .simulation import Simulation

    serve(int(sys.argv[1]), int(sys.argv[2]), Simulation)
