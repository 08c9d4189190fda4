package dualarm.client;

import java.util.Arrays;

/**
 * The server's answer to one arm (message type 2): the monitor's verdict and what to command.
 *
 * <p>Immutable. Units are SI (m, N/m, N, s). Unsigned wire integers: {@code seq},
 * {@code seqLeft}, {@code seqRight} and {@code tick} are u64 held in a {@code long} (compare
 * with {@link Long#compareUnsigned}); {@code epoch} is a u32 held in a {@code long}
 * (0 .. 2^32 - 1).
 */
public final class StateCommand {
    /** State code 0: dc at or above df, the compliant stiffness. */
    public static final int SAFE = 0;
    /** State code 1: dc below df, the stiff value. */
    public static final int DETECTED = 1;
    /** State code 2: the tick could not be judged (or the link watchdog fired); the stiff value. */
    public static final int FAULT = 2;
    /** State code 3: a policy stops the arms: hold, with the commanded stiffness. */
    public static final int STOP = 3;
    /** Trigger code 2: a tick made by the server's watchdog timer. */
    public static final int TRIGGER_WATCHDOG = 2;

    /** State names by code. */
    static final String[] STATES = {"safe", "detected", "fault", "stop"};
    /** Fault names by code (0: none), docs/reference/protocol.md "States and fault codes". */
    static final String[] FAULTS = {"", "nonfinite_left", "nonfinite_right", "limit_left",
        "limit_right", "missing_left", "missing_right", "shape_left", "shape_right", "time",
        "stale_left", "stale_right", "internal"};
    /** Trigger names by code. */
    static final String[] TRIGGERS = {"left", "right", "watchdog"};
    /** Segment names by pair index 0..3 (-1: unknown). */
    static final String[] SEGMENTS = {"AB", "BC", "CD", "DE"};

    private final int version;
    private final Arm arm;
    private final long seq;
    private final long epoch;
    private final double t;
    private final double distance;
    private final double clearance;
    private final double threshold;
    private final double stiffnessLeft;
    private final double stiffnessRight;
    private final double tEcho;
    private final long seqLeft;
    private final long seqRight;
    private final long tick;
    private final int pairLeft;
    private final int pairRight;
    private final int state;
    private final int fault;
    private final int trigger;
    private final double[] forceLeft;
    private final double[] forceRight;
    private final boolean hasElements;
    private final int elementLeft;
    private final int elementRight;

    StateCommand(int version, Arm arm, long seq, long epoch, double t, double distance,
                 double clearance, double threshold, double stiffnessLeft,
                 double stiffnessRight, double tEcho, long seqLeft, long seqRight, long tick,
                 int pairLeft, int pairRight, int state, int fault, int trigger,
                 double[] forceLeft, double[] forceRight, boolean hasElements,
                 int elementLeft, int elementRight) {
        this.version = version;
        this.arm = arm;
        this.seq = seq;
        this.epoch = epoch;
        this.t = t;
        this.distance = distance;
        this.clearance = clearance;
        this.threshold = threshold;
        this.stiffnessLeft = stiffnessLeft;
        this.stiffnessRight = stiffnessRight;
        this.tEcho = tEcho;
        this.seqLeft = seqLeft;
        this.seqRight = seqRight;
        this.tick = tick;
        this.pairLeft = pairLeft;
        this.pairRight = pairRight;
        this.state = state;
        this.fault = fault;
        this.trigger = trigger;
        this.forceLeft = forceLeft.clone();
        this.forceRight = forceRight.clone();
        this.hasElements = hasElements;
        this.elementLeft = elementLeft;
        this.elementRight = elementRight;
    }

    /** Protocol version of the datagram (1 or 2). */
    public int version() {
        return version;
    }

    /** The arm this command is addressed to. */
    public Arm arm() {
        return arm;
    }

    /** The server's sequence number towards this arm (u64): 1 with its first answer, +1 per answer. */
    public long seq() {
        return seq;
    }

    /** The server's epoch (u32): its session id. */
    public long epoch() {
        return epoch;
    }

    /**
     * The server's timestamp, s: the time of the tick on the server's monotonic clock (the
     * arrival of the triggering datagram, or the watchdog timer's time). Not comparable with
     * this controller's clock.
     */
    public double t() {
        return t;
    }

    /** d, m: centre-line distance of the closest pair; NaN when unknown (fault state only). */
    public double distance() {
        return distance;
    }

    /** dc = d - r_i - r_j, m; NaN when unknown (fault state only). */
    public double clearance() {
        return clearance;
    }

    /** df, m: the detection threshold in effect; never NaN. */
    public double threshold() {
        return threshold;
    }

    /** Commanded Cartesian stiffness per axis for the left arm, N/m. */
    public double stiffnessLeft() {
        return stiffnessLeft;
    }

    /** Commanded Cartesian stiffness per axis for the right arm, N/m. */
    public double stiffnessRight() {
        return stiffnessRight;
    }

    /** The stiffness commanded to the addressed arm (this controller), N/m. */
    public double stiffness() {
        return arm == Arm.LEFT ? stiffnessLeft : stiffnessRight;
    }

    /** The {@code t} of the last joint state the server accepted from the addressed arm, s (its clock). */
    public double tEcho() {
        return tEcho;
    }

    /** seq of the left joint state this tick used (0: none yet). */
    public long seqLeft() {
        return seqLeft;
    }

    /** seq of the right joint state this tick used (0: none yet). */
    public long seqRight() {
        return seqRight;
    }

    /** seq of the given arm's joint state this tick used (0: none yet). */
    public long seqOf(Arm a) {
        return a == Arm.LEFT ? seqLeft : seqRight;
    }

    /** The server's tick number, 1, 2, 3, ... */
    public long tick() {
        return tick;
    }

    /** Closest left segment: 0 AB, 1 BC, 2 CD, 3 DE, -1 unknown. */
    public int pairLeft() {
        return pairLeft;
    }

    /** Closest right segment, same coding. */
    public int pairRight() {
        return pairRight;
    }

    /** The closest pair as the log writes it ("DE-B'C'"), "" when unknown. */
    public String pairName() {
        if (pairLeft < 0 || pairRight < 0) {
            return "";
        }
        String r = SEGMENTS[pairRight];
        return SEGMENTS[pairLeft] + "-" + r.charAt(0) + "'" + r.charAt(1) + "'";
    }

    /**
     * True when the datagram carries the closest pair in the system's own elements (flag bit
     * 2: a per-link system's server answering a controller that asked,
     * {@link Codec#setWantElements}); false otherwise (the pair in key segments is all there is).
     */
    public boolean hasElements() {
        return hasElements;
    }

    /**
     * The closest left element of a per-link system: an index into its left links (the order
     * of the {@code [[links.left]]} tables that {@code dualarm config} prints, the first 0), -1
     * unknown or not sent ({@link #hasElements()}).
     */
    public int elementLeft() {
        return elementLeft;
    }

    /** The closest right element: an index into the {@code [[links.right]]}, same coding. */
    public int elementRight() {
        return elementRight;
    }

    /** State code: {@link #SAFE}, {@link #DETECTED}, {@link #FAULT} or {@link #STOP}. */
    public int state() {
        return state;
    }

    /** "safe", "detected", "fault" or "stop". */
    public String stateName() {
        return STATES[state];
    }

    /** True only in the "safe" state. */
    public boolean isSafe() {
        return state == SAFE;
    }

    /** Fault code, 0 = none (docs/reference/protocol.md table). */
    public int fault() {
        return fault;
    }

    /** Fault name, "" = none ("stale_left", "missing_right", ...). */
    public String faultName() {
        return FAULTS[fault];
    }

    /** Trigger code: 0 left joint state, 1 right joint state, 2 watchdog timer. */
    public int trigger() {
        return trigger;
    }

    /** "left", "right" or "watchdog". */
    public String triggerName() {
        return TRIGGERS[trigger];
    }

    /** True when this arm's own joint state made the tick (then now - tEcho is a round trip). */
    public boolean triggeredByAddressee() {
        return trigger == arm.id();
    }

    /** Repulsion force for the left arm (x, y, z), N, in O_base; NaN in version 1. A copy. */
    public double[] forceLeft() {
        return forceLeft.clone();
    }

    /** Repulsion force for the right arm (x, y, z), N, in O_base; NaN in version 1. A copy. */
    public double[] forceRight() {
        return forceRight.clone();
    }

    /** The force commanded to the addressed arm (this controller), N, O_base. A copy. */
    public double[] force() {
        return arm == Arm.LEFT ? forceLeft() : forceRight();
    }

    @Override
    public String toString() {
        return "StateCommand(v" + version + " to " + arm + ", epoch " + epoch + ", seq "
            + Long.toUnsignedString(seq) + ", tick " + Long.toUnsignedString(tick) + ", "
            + stateName() + (fault != 0 ? " " + faultName() : "") + ", d " + distance
            + " m, dc " + clearance + " m, df " + threshold + " m, stiffness " + stiffnessLeft
            + "/" + stiffnessRight + " N/m, force " + Arrays.toString(force()) + " N, trigger "
            + triggerName() + (hasElements ? ", elements " + elementLeft + "/" + elementRight
            : "") + ")";
    }
}
