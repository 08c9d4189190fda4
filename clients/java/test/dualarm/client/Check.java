package dualarm.client;

/** A tiny assertion helper for the plain-main tests: counts checks, collects failures. */
final class Check {
    int passed;
    int failed;

    void that(boolean ok, String what) {
        if (ok) {
            passed++;
        } else {
            failed++;
            System.out.println("FAIL: " + what);
        }
    }

    void equal(Object expected, Object actual, String what) {
        boolean ok = expected == null ? actual == null : expected.equals(actual);
        that(ok, what + ": expected " + expected + ", got " + actual);
    }

    /** Bit-identical doubles (so -0.0 differs from 0.0 and NaN equals NaN). */
    void sameBits(double expected, double actual, String what) {
        that(Double.doubleToRawLongBits(expected) == Double.doubleToRawLongBits(actual),
            what + ": expected " + expected + ", got " + actual);
    }

    int finish(String name) {
        System.out.println(name + ": " + passed + " checks passed, " + failed + " failed");
        return failed == 0 ? 0 : 1;
    }
}
