package dualarm.client;

/** The two arms and their ids on the wire (header byte 6). */
public enum Arm {
    /** Arm id 0. */
    LEFT(0, "left"),
    /** Arm id 1. */
    RIGHT(1, "right");

    private final int id;
    private final String wireName;

    Arm(int id, String wireName) {
        this.id = id;
        this.wireName = wireName;
    }

    /** The arm id on the wire: 0 left, 1 right. */
    public int id() {
        return id;
    }

    /** "left" or "right", as in the key file and docs/reference/protocol.md. */
    public String wireName() {
        return wireName;
    }

    /** The other arm. */
    public Arm other() {
        return this == LEFT ? RIGHT : LEFT;
    }

    /** The arm of id 0 or 1; IllegalArgumentException otherwise. */
    public static Arm ofId(int id) {
        if (id == 0) {
            return LEFT;
        }
        if (id == 1) {
            return RIGHT;
        }
        throw new IllegalArgumentException("arm id must be 0 (left) or 1 (right), got " + id);
    }

    /** The arm named "left" or "right" (exactly, lower case); IllegalArgumentException otherwise. */
    public static Arm ofName(String name) {
        if ("left".equals(name)) {
            return LEFT;
        }
        if ("right".equals(name)) {
            return RIGHT;
        }
        throw new IllegalArgumentException("arm must be \"left\" or \"right\", got \"" + name + "\"");
    }

    @Override
    public String toString() {
        return wireName;
    }
}
