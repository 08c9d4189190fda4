package dualarm.client;

/**
 * The per-cycle decision of a controller from its link to the monitor: which Cartesian
 * stiffness to command, whether to hold the motion, and which force to add.
 *
 * <p>Rules (docs/reference/protocol.md): until the first valid answer, and whenever the link watchdog
 * reports a fault ({@code no_answer}, {@code stale_answer}), the controller is in its own fail-safe: the fail-safe
 * stiffness, hold, no force. With a live link it applies the stiffness and force addressed
 * to it by the newest valid answer; in the {@code fault} and {@code stop} states it also
 * holds the motion. Pure logic, no I/O: call {@link #update(MonitorClient)} once per cycle
 * after receiving, then apply the decision.
 */
public final class Guard {
    /**
     * The smallest fail-safe stiffness taken, N/m: the monitor's compliant value (the paper's
     * 100 N/m); a fail-safe is stiff (3000 N/m by default), so less is a unit mistake.
     */
    public static final double MIN_FAIL_SAFE_STIFFNESS = 100.0;
    private final double failSafeStiffness;
    private double applied = Double.NaN;

    /** The decision of one cycle. */
    public static final class Decision {
        private final double stiffness;
        private final boolean hold;
        private final boolean changed;
        private final boolean failSafe;
        private final double[] force;
        private final String reason;

        Decision(double stiffness, boolean hold, boolean changed, boolean failSafe,
                 double[] force, String reason) {
            this.stiffness = stiffness;
            this.hold = hold;
            this.changed = changed;
            this.failSafe = failSafe;
            this.force = force;
            this.reason = reason;
        }

        /** Cartesian stiffness per translational axis to command, N/m. */
        public double stiffness() {
            return stiffness;
        }

        /** True: hold the motion (fault, stop, or no live link). */
        public boolean hold() {
            return hold;
        }

        /** True when the stiffness differs from the previous decision's (or on the first call). */
        public boolean changed() {
            return changed;
        }

        /** True while the controller is in its own fail-safe (no live link). */
        public boolean failSafe() {
            return failSafe;
        }

        /** Force to add (x, y, z), N, in O_base (docs/reference/protocol.md mounting); zeros when none. A copy. */
        public double[] force() {
            return force.clone();
        }

        /** Why (empty in the normal states): "no_answer", "no answer yet", "fault stale_left", "stop". */
        public String reason() {
            return reason;
        }

        @Override
        public String toString() {
            return "Decision(stiffness " + stiffness + " N/m, " + (hold ? "hold" : "move")
                + (changed ? ", changed" : "") + (reason.isEmpty() ? "" : ", " + reason) + ")";
        }
    }

    /**
     * @param failSafeStiffness the controller's own stiff value, N/m, used without a live link
     *     (at least the monitor's stiff value, 3000 N/m by default)
     */
    public Guard(double failSafeStiffness) {
        if (!(failSafeStiffness >= MIN_FAIL_SAFE_STIFFNESS)
                || Double.isInfinite(failSafeStiffness)) {
            throw new IllegalArgumentException("failSafeStiffness must be a finite number >= "
                + MIN_FAIL_SAFE_STIFFNESS + " N/m (the monitor's compliant value; kN/m given?), "
                + "got " + failSafeStiffness);
        }
        this.failSafeStiffness = failSafeStiffness;
    }

    /** The decision from the client's newest valid answer and its link watchdog, now. */
    public Decision update(MonitorClient client) {
        return update(client.last(), client.linkFault(), client.received() > 0);
    }

    /**
     * The decision from an answer and the link's state.
     *
     * @param last the newest valid answer (null: none yet)
     * @param linkFault "" while the link is alive, else why not ({@link MonitorClient#linkFault()})
     * @param answered whether any valid answer came since the client opened
     */
    public Decision update(StateCommand last, String linkFault, boolean answered) {
        double k;
        boolean hold;
        boolean fs;
        String why;
        double[] f = {0.0, 0.0, 0.0};
        if (last == null || !answered || !linkFault.isEmpty()) {
            k = failSafeStiffness;
            hold = true;
            fs = true;
            why = last == null || !answered ? "no answer yet" : linkFault;
        } else {
            k = last.stiffness();
            fs = false;
            hold = last.state() == StateCommand.FAULT || last.state() == StateCommand.STOP;
            why = last.state() == StateCommand.FAULT ? "fault " + last.faultName()
                : last.state() == StateCommand.STOP ? "stop" : "";
            double[] g = last.force();
            if (Double.isFinite(g[0]) && Double.isFinite(g[1]) && Double.isFinite(g[2])) {
                f = g;  // version 1 carries no forces (NaN): none
            }
        }
        boolean changed = Double.doubleToLongBits(k) != Double.doubleToLongBits(applied);
        applied = k;
        return new Decision(k, hold, changed, fs, f, why);
    }
}
