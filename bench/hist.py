#!/usr/bin/env python3
"""Percentiles of a cyclictest --histfile histogram (1 us buckets), printed
as `min p50 p99 p999 max` in microseconds. Usage: hist.py FILE"""
import sys


def main():
    counts, mx, mn = [], None, None
    with open(sys.argv[1]) as f:
        for line in f:
            if line.startswith("# Max Latencies:"):
                mx = int(line.split(":")[1].split()[0])
            elif line.startswith("# Min Latencies:"):
                mn = int(line.split(":")[1].split()[0])
            elif line.strip() and not line.startswith("#"):
                us, n = line.split()[:2]
                counts.append((int(us), int(n)))
    total = sum(n for _, n in counts)

    def q(p):
        rank, seen = max(1, round(total * p + 0.4999)), 0
        for us, n in counts:
            seen += n
            if seen >= rank:
                return us
        return mx

    print(mn, q(0.5), q(0.99), q(0.999), mx)


if __name__ == "__main__":
    main()
