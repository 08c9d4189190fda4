package dualarm.client;

/**
 * Why a received StateCommand was dropped (docs/reference/protocol.md), in the order the client checks.
 *
 * <p>The client checks, and a datagram is dropped with the first that fails: {@link #SHORT}
 * (fewer than 36 bytes), {@link #MAGIC}, {@link #VERSION}, {@link #TYPE} (not a StateCommand),
 * {@link #SHORT} (fewer than 176 bytes in version 2, 116 in version 1), {@link #LONG}, then in
 * version 2 {@link #ARM} (not addressed to this arm: the arm byte selects the key) and
 * {@link #TAG}; in version 1 {@link #CRC} and {@link #ARM} (an id other than 0 or 1); then
 * {@link #FLAGS} (header flags or reserved bytes 20-23), {@link #NONFINITE} ({@code t}),
 * {@link #FLAGS} (state, fault, trigger code, reserved bytes 109-111, pair index),
 * {@link #NONFINITE} (df, the stiffness values, the forces); in version 1 {@link #ARM}
 * (addressed to the other arm); the session checks {@link #OLD} (same server epoch, seq not
 * above the last accepted) and, version 2 only, {@link #OLD_EPOCH} (a server epoch below the
 * current one); and {@link #ECHO} (its t_echo is not the t of a joint state this client sent
 * in the last second).
 */
public enum Drop {
    /** Fewer bytes than the header + 4, or than a StateCommand. */
    SHORT("short"),
    /** Does not start with ASCII "DARM". */
    MAGIC("magic"),
    /** A version other than the client's (2 with a key, 1 without). */
    VERSION("version"),
    /** Not a StateCommand (a JointState, or an unknown type). */
    TYPE("type"),
    /** More bytes than a StateCommand. */
    LONG("long"),
    /** Version 1: the CRC-32 does not match. */
    CRC("crc"),
    /** Addressed to the other arm, or an arm id other than 0 and 1. */
    ARM("arm"),
    /** Version 2: the HMAC tag does not verify under this arm's key. */
    TAG("tag"),
    /** An unknown flag bit, a non-zero reserved byte, or a code or pair index outside its table. */
    FLAGS("flags"),
    /** NaN or infinity in t, df, a stiffness or (version 2) a force. */
    NONFINITE("nonfinite"),
    /** Version 2: a server epoch below the current one (a replay of an earlier server run). */
    OLD_EPOCH("old_epoch"),
    /** The same server epoch and a seq not above the last accepted one (a replay or a duplicate). */
    OLD("old"),
    /**
     * Its t_echo is not the t of a joint state this client sent in the last
     * {@link MonitorClient#ECHO_WINDOW_S} s: a replayed answer (a recording of another
     * session), or one to another controller's session.
     */
    ECHO("echo");

    private final String reason;

    Drop(String reason) {
        this.reason = reason;
    }

    /** The reason as docs/reference/protocol.md and the Python client name it ("short", "tag", ...). */
    public String reason() {
        return reason;
    }

    @Override
    public String toString() {
        return reason;
    }
}
