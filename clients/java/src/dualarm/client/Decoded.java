package dualarm.client;

/** The result of checking one received datagram: a {@link StateCommand} or a {@link Drop} reason. */
public final class Decoded {
    private final StateCommand command;
    private final Drop drop;

    private Decoded(StateCommand command, Drop drop) {
        this.command = command;
        this.drop = drop;
    }

    static Decoded of(StateCommand command) {
        return new Decoded(command, null);
    }

    static Decoded of(Drop drop) {
        return new Decoded(null, drop);
    }

    /** True if the datagram passed every check. */
    public boolean ok() {
        return command != null;
    }

    /** The command, or null if dropped. */
    public StateCommand command() {
        return command;
    }

    /** The reason it was dropped, or null if it passed. */
    public Drop drop() {
        return drop;
    }

    @Override
    public String toString() {
        return command != null ? command.toString() : "Drop(" + drop + ")";
    }
}
