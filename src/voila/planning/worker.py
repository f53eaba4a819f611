"""Entry point of a VOPP worker process: ``python -m voila.planning.worker FD THREADS``
(started by :class:`voila.planning.parallel.WorkerPool`, not by hand)."""

import sys

from voila.planning.parallel import serve

if __name__ == "__main__":
    serve(int(sys.argv[1]), int(sys.argv[2]))
