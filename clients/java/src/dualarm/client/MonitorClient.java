package dualarm.client;

import java.io.Closeable;
import java.io.IOException;
import java.net.Inet6Address;
import java.net.InetAddress;
import java.net.InetSocketAddress;
import java.net.PortUnreachableException;
import java.net.SocketAddress;
import java.net.StandardProtocolFamily;
import java.net.StandardSocketOptions;
import java.nio.ByteBuffer;
import java.nio.channels.DatagramChannel;
import java.nio.channels.SelectionKey;
import java.nio.channels.Selector;
import java.util.EnumMap;
import java.util.Map;

/**
 * One arm controller's end of the dualarm monitor link (docs/reference/protocol.md).
 *
 * <p>Each control cycle: {@link #send(double[], double[])} the joint state, then
 * {@link #poll()} (or {@link #receive(double)}) the server's answers, and check
 * {@link #linkFault()}: while it is non-empty (and before the first answer) the controller
 * stays in its own fail-safe. The client numbers its JointStates 1, 2, 3, ... within an
 * epoch (with a key: the Unix time in s at start, above every earlier epoch of this JVM for
 * this arm); it sends from one UDP socket and receives on it.
 *
 * <p>Every received datagram is checked ({@link Codec#decodeStateCommand} and the session
 * rules): the first valid StateCommand is accepted whatever its server epoch and seq; after
 * it, one with the same server epoch must have a seq above the last accepted ({@link
 * Drop#OLD} otherwise), and in version 2 one with a lower server epoch is dropped ({@link
 * Drop#OLD_EPOCH}); a higher epoch (a server restart) is accepted. Last, its t_echo must be
 * the t of a joint state this client sent in the last {@link #ECHO_WINDOW_S} s ({@link
 * Drop#ECHO} otherwise: a replayed answer, the first one a client takes included). Drops are
 * counted by reason ({@link #drops()}).
 *
 * <p>The link watchdog ({@link #linkFault()}) measures the age of the joint state the newest
 * valid answer judged (the send time of its t_echo): answers that come late, or that keep
 * echoing an old state because this arm's joint states no longer reach the monitor, are a
 * link fault ("stale_answer") though they keep coming. Give every joint state its own t
 * ({@link #send(double[], double[])} does).
 *
 * <p>Not thread-safe: call it from one thread (the control loop). Allocates one
 * {@link StateCommand} per accepted answer, nothing per sent datagram.
 */
public final class MonitorClient implements Closeable {
    /** The server's default port. */
    public static final int DEFAULT_PORT = 47474;
    /** Default link watchdog, s (as the Python client and {@code dualarm feed}). */
    public static final double DEFAULT_TIMEOUT_S = 0.1;

    /**
     * How long the client remembers the send time of a joint state for the answers that echo
     * it, s; also the largest link watchdog it takes (an answer to an older state is stale).
     */
    public static final double ECHO_WINDOW_S = 1.0;
    private static final long ECHO_WINDOW_NS = 1_000_000_000L;
    /** Joint states remembered (a 1 kHz loop's second, and more). */
    private static final int ECHO_SLOTS = 2048;
    private static final long[] LAST_EPOCH = new long[2];

    private final Arm arm;
    private final InetSocketAddress server;
    private final Codec codec;
    private final long timeoutNs;
    private final DatagramChannel channel;
    private final Selector selector;
    private final byte[] out = new byte[Codec.JOINT_STATE_SIZE_V2];
    private final ByteBuffer outBuf = ByteBuffer.wrap(out);
    private final byte[] in = new byte[2048];
    private final byte[] lastRaw = new byte[Codec.STATE_COMMAND_SIZE_V2];
    private int lastRawLen;
    private final ByteBuffer inBuf = ByteBuffer.wrap(in);
    private final EnumMap<Drop, Long> drops = new EnumMap<Drop, Long>(Drop.class);

    private long epoch;
    private long seq;
    private long sent;
    private long received;
    private long refused;
    private long sendErrors;
    private boolean haveServer;
    private long serverEpoch;
    private long serverSeq;
    private long firstSendNs;
    private boolean sentAny;
    private long lastAnswerNs;
    private long lastJudgedNs;
    private double lastT;   // t of the last joint state sent (finite)
    private boolean haveLastT;
    private final long[] sentT = new long[ECHO_SLOTS];    // raw bits of each sent t
    private final long[] sentNs = new long[ECHO_SLOTS];   // its System.nanoTime() at send
    private int sentNext;
    private int sentCount;
    private StateCommand last;
    private double lastRoundTrip = Double.NaN;

    /**
     * Open a client with the default link watchdog ({@value #DEFAULT_TIMEOUT_S} s) and a new epoch.
     *
     * @see #MonitorClient(Arm, InetSocketAddress, byte[], double, long)
     */
    public MonitorClient(Arm arm, InetSocketAddress server, byte[] key) throws IOException {
        this(arm, server, key, DEFAULT_TIMEOUT_S, -1);
    }

    /**
     * Open a client.
     *
     * @param arm the arm this controller drives
     * @param server the monitor's address (host, port), e.g. 127.0.0.1:47474
     * @param key this arm's key ({@link KeyFile#load}): protocol 2; null: protocol 1
     *     (unauthenticated, loopback only)
     * @param timeoutS link watchdog, s, in (0, {@value #ECHO_WINDOW_S}]: {@link #linkFault()}
     *     reports "no_answer" when no valid answer came for longer than this since the first
     *     send or the last answer, "stale_answer" when the newest valid answer judged a joint
     *     state sent longer ago than this
     * @param epoch the first epoch (u32), or -1 for a new one ({@link #newEpoch(Arm)}); give
     *     one explicitly when the wall clock cannot be trusted to have advanced since the last
     *     run (version-2 epochs must increase: keep the last one and use it + 1)
     * @throws IllegalArgumentException for a bad argument
     * @throws IOException if the socket cannot be opened
     */
    public MonitorClient(Arm arm, InetSocketAddress server, byte[] key, double timeoutS,
                         long epoch) throws IOException {
        if (arm == null) {
            throw new IllegalArgumentException("arm must be LEFT or RIGHT, got null");
        }
        if (server == null || server.isUnresolved()) {
            throw new IllegalArgumentException("server must be a resolved host and port, got "
                + server);
        }
        if (!(timeoutS > 0) || !(timeoutS <= ECHO_WINDOW_S)) {
            throw new IllegalArgumentException("timeoutS must be a number in (0, "
                + ECHO_WINDOW_S + "] (s; milliseconds given?), got " + timeoutS);
        }
        if (epoch < -1 || epoch > 0xFFFFFFFFL) {
            throw new IllegalArgumentException("epoch must be in [0, 2^32) or -1, got " + epoch);
        }
        this.arm = arm;
        this.server = server;
        this.codec = new Codec(arm, key);
        this.timeoutNs = Math.max(1L, Math.round(timeoutS * 1e9));
        InetAddress host = server.getAddress();
        boolean v6 = host instanceof Inet6Address;
        DatagramChannel ch = DatagramChannel.open(v6 ? StandardProtocolFamily.INET6
            : StandardProtocolFamily.INET);
        Selector sel = null;
        try {
            ch.setOption(StandardSocketOptions.SO_RCVBUF, 1 << 20);
            ch.bind(new InetSocketAddress(host.isLoopbackAddress() ? host : null, 0));
            ch.configureBlocking(false);
            sel = Selector.open();
            ch.register(sel, SelectionKey.OP_READ);
        } catch (IOException | RuntimeException e) {
            if (sel != null) {
                sel.close();
            }
            ch.close();
            throw e;
        }
        this.channel = ch;
        this.selector = sel;
        restart(epoch);
    }

    /**
     * A version-2 epoch for {@code arm}: the Unix time in s, above the last one this JVM made
     * for that arm (two sessions within one second still increase), never 0.
     */
    public static synchronized long newEpoch(Arm arm) {
        long now = (System.currentTimeMillis() / 1000L) & 0xFFFFFFFFL;
        long e = Math.max(Math.max(now, LAST_EPOCH[arm.id()] + 1), 1L) & 0xFFFFFFFFL;
        LAST_EPOCH[arm.id()] = e;
        return e;
    }

    /**
     * Start a new session: a new epoch ({@link #newEpoch(Arm)} with a key, else random
     * non-zero) and sequence numbers from 1 again. The server's epoch and seq stay known.
     *
     * @return the new epoch
     */
    public long restart() {
        return restart(-1);
    }

    /** {@link #restart()} with the given epoch (u32), or -1 for a new one. */
    public long restart(long newEpoch) {
        if (newEpoch < -1 || newEpoch > 0xFFFFFFFFL) {
            throw new IllegalArgumentException("epoch must be in [0, 2^32) or -1, got "
                + newEpoch);
        }
        if (newEpoch >= 0) {
            epoch = newEpoch;
        } else if (codec.version() == 2) {
            epoch = newEpoch(arm);
        } else {
            long e;
            do {
                e = new java.security.SecureRandom().nextInt() & 0xFFFFFFFFL;
            } while (e == 0 || e == epoch);
            epoch = e;
        }
        seq = 0;
        return epoch;
    }

    /**
     * Send one joint state stamped with this controller's monotonic clock
     * ({@code System.nanoTime() / 1e9}); returns its seq.
     *
     * @param q 7 joint angles, rad, joint 1 first
     * @param qdot 7 joint velocities, rad/s, or null
     */
    public long send(double[] q, double[] qdot) throws IOException {
        return send(q, qdot, System.nanoTime() * 1e-9);
    }

    /**
     * Send one joint state with sender timestamp {@code t} (s, a monotonic clock of this
     * controller; {@link #lastRoundTripS()} assumes {@code System.nanoTime() / 1e9});
     * returns its seq. {@code t} must increase from one joint state to the next
     * (IllegalArgumentException otherwise): the answers echo it, and the echo check and the
     * stale-answer watchdog take the echoed t for the joint state the monitor judged.
     */
    public long send(double[] q, double[] qdot, double t) throws IOException {
        boolean finite = !Double.isNaN(t) && !Double.isInfinite(t);
        if (finite && haveLastT && !(t > lastT)) {
            throw new IllegalArgumentException("t must increase from one joint state to the "
                + "next (s, a monotonic clock), got " + t + " after " + lastT + ": the answers "
                + "echo t, and a repeated t would let an old answer pass for a new one");
        }
        int n = codec.encodeJointState(out, seq + 1, epoch, t, q, qdot);
        seq += 1;
        outBuf.clear().limit(n);
        long now = System.nanoTime();
        if (finite) {  // a NaN/inf t is sent for the monitor to drop: nothing echoes it
            lastT = t;
            haveLastT = true;
            sentT[sentNext] = Double.doubleToRawLongBits(t);
            sentNs[sentNext] = now;
            sentNext = (sentNext + 1) % ECHO_SLOTS;
            sentCount = Math.min(sentCount + 1, ECHO_SLOTS);
        }
        sendBuffer(outBuf);
        if (!sentAny) {
            sentAny = true;
            firstSendNs = now;
        }
        return seq;
    }

    /**
     * The System.nanoTime() at which the joint state stamped {@code t} was sent, newest
     * first, within the last ECHO_WINDOW_S s of {@code nowNs}; -1 if none.
     */
    private long sentAt(double t, long nowNs) {
        long bits = Double.doubleToRawLongBits(t);
        for (int k = 1; k <= sentCount; k++) {
            int i = (sentNext - k + ECHO_SLOTS) % ECHO_SLOTS;
            if (nowNs - sentNs[i] > ECHO_WINDOW_NS) {
                return -1;
            }
            if (sentT[i] == bits) {
                return sentNs[i];
            }
        }
        return -1;
    }

    /** Send bytes as they are (tests, fault injection). */
    public void sendRaw(byte[] data, int n) throws IOException {
        sendBuffer(ByteBuffer.wrap(data, 0, n));
    }

    private void sendBuffer(ByteBuffer b) throws IOException {
        try {
            if (channel.send(b, server) > 0) {
                sent++;
            } else {
                sendErrors++;  // socket buffer full: the datagram is not sent
            }
        } catch (PortUnreachableException e) {
            refused++;  // ICMP from an earlier datagram: nobody listens there (yet)
        }
    }

    /**
     * Every answer queued now, checked; returns the newest valid one, or null if none came.
     * Never waits. Use it once per control cycle after {@link #send}.
     */
    public StateCommand poll() throws IOException {
        StateCommand newest = null;
        StateCommand c;
        while ((c = next()) != null) {
            newest = c;
        }
        return newest;
    }

    /**
     * The next valid answer, waiting at most {@code timeoutS} s (0: do not wait; waits are
     * rounded up to whole ms); null on timeout. Invalid datagrams are counted and skipped.
     */
    public StateCommand receive(double timeoutS) throws IOException {
        if (!(timeoutS >= 0)) {
            throw new IllegalArgumentException("timeoutS must be >= 0, got " + timeoutS);
        }
        long deadline = System.nanoTime() + Math.round(Math.min(timeoutS, 1e6) * 1e9);
        while (true) {
            StateCommand c = next();
            if (c != null) {
                return c;
            }
            long left = deadline - System.nanoTime();
            if (left <= 0) {
                return null;
            }
            selector.select(Math.max(1L, (left + 999_999L) / 1_000_000L));
            selector.selectedKeys().clear();
        }
    }

    /** The next valid queued answer or null; drops the invalid ones on the way. */
    private StateCommand next() throws IOException {
        while (true) {
            inBuf.clear();
            SocketAddress from;
            try {
                from = channel.receive(inBuf);
            } catch (PortUnreachableException e) {
                refused++;
                continue;
            }
            if (from == null) {
                return null;
            }
            StateCommand c = judge(in, inBuf.position());
            if (c != null) {
                return c;
            }
        }
    }

    /**
     * Judge one datagram as if received now: the accepted command, or null (the drop is
     * counted). Public for tests and for controllers with their own socket.
     */
    public StateCommand judge(byte[] data, int n) {
        Decoded d = codec.decodeStateCommand(data, n);
        Drop reason = d.drop();
        StateCommand c = d.command();
        long now = System.nanoTime();
        long judgedNs = -1;
        if (c != null) {
            if (c.arm() != arm) {
                reason = Drop.ARM;
            } else if (haveServer && c.epoch() == serverEpoch
                    && Long.compareUnsigned(c.seq(), serverSeq) <= 0) {
                reason = Drop.OLD;
            } else if (codec.version() == 2 && haveServer && c.epoch() < serverEpoch) {
                reason = Drop.OLD_EPOCH;
            } else if ((judgedNs = sentAt(c.tEcho(), now)) < 0) {
                reason = Drop.ECHO;
            }
        }
        if (reason != null) {
            Long k = drops.get(reason);
            drops.put(reason, k == null ? 1L : k + 1L);
            return null;
        }
        haveServer = true;
        serverEpoch = c.epoch();
        serverSeq = c.seq();
        received++;
        lastAnswerNs = now;
        lastJudgedNs = judgedNs;
        last = c;
        lastRawLen = Math.min(n, lastRaw.length);
        System.arraycopy(data, 0, lastRaw, 0, lastRawLen);
        if (c.triggeredByAddressee()) {
            lastRoundTrip = now * 1e-9 - c.tEcho();
        }
        return c;
    }

    /** {@link #linkFault(long)} now. */
    public String linkFault() {
        return linkFault(System.nanoTime());
    }

    /**
     * "" while the link is alive, else why not: "no_answer" (no valid answer for more than
     * the watchdog timeout since the first send or the last answer) or "stale_answer"
     * (answers come, but the newest judged a joint state sent more than the timeout ago: late
     * answers, or this arm's joint states no longer reach the monitor). Before the first
     * send: "". The controller must then be in its own fail-safe (stiff); so must it before
     * its first valid answer ({@link #linkUp()}).
     *
     * @param nowNs {@code System.nanoTime()}
     */
    public String linkFault(long nowNs) {
        if (!sentAny) {
            return "";
        }
        if (received == 0) {
            return nowNs - firstSendNs > timeoutNs ? "no_answer" : "";
        }
        if (nowNs - lastAnswerNs > timeoutNs) {
            return "no_answer";
        }
        return nowNs - lastJudgedNs > timeoutNs ? "stale_answer" : "";
    }

    /** {@code System.nanoTime()} when the newest valid answer came (0 before one). */
    public long lastAnswerNs() {
        return lastAnswerNs;
    }

    /**
     * {@code System.nanoTime()} when this client sent the joint state the newest valid answer
     * judged (its t_echo; 0 before an answer): {@code now - lastJudgedNs()} is the age of what
     * the monitor judged, the quantity the link watchdog bounds.
     */
    public long lastJudgedNs() {
        return lastJudgedNs;
    }

    /**
     * Why no valid answer came, in one line, for the operator after a link fault (the words
     * of the Python client's {@code no_answer_reason}): answers that failed authentication
     * (a wrong key), a "port unreachable" the system reported, answers dropped for another
     * reason (with their counts), answers that judged only old joint states, or none at all.
     */
    public String noAnswerReason() {
        String where = server.getAddress().getHostAddress() + ":" + server.getPort();
        Long tag = drops.get(Drop.TAG);
        if (tag != null && tag > 0) {
            return "no valid answer: " + tag + " answers failed authentication (wrong key?): "
                + "the answers from " + where + " are not tagged with this arm's key";
        }
        if (refused > 0 && received == 0) {
            return "no answer: nothing listens at " + where + " (ICMP port unreachable "
                + refused + " time(s))";
        }
        if (dropped() > 0) {
            return "no valid answer: " + dropped() + " answers dropped (" + drops + ")";
        }
        if (received > 0 && "stale_answer".equals(linkFault())) {
            return "the answers from " + where + " judge joint states older than the "
                + "watchdog: late answers, or this arm's joint states do not reach the monitor";
        }
        if (received > 0) {
            return "the server at " + where + " stopped answering";
        }
        return "the server at " + where + " did not answer: not running, unreachable, it does "
            + "not know this arm's key, or this arm's angles are outside the joint limits "
            + "(e.g. degrees); a monitor drops such joint states as `tag` or `limit` and "
            + "prints a line naming their sender";
    }

    /** True once a valid answer came and while {@link #linkFault()} is "". */
    public boolean linkUp() {
        return received > 0 && linkFault().isEmpty();
    }

    /** The last accepted answer, or null. */
    public StateCommand last() {
        return last;
    }

    /** A copy of the bytes of the last accepted answer (for a recorder), or an empty array. */
    public byte[] lastDatagram() {
        byte[] b = new byte[lastRawLen];
        System.arraycopy(lastRaw, 0, b, 0, lastRawLen);
        return b;
    }

    /**
     * now - tEcho of the last accepted answer that this arm's own joint state triggered, s
     * (NaN before one); meaningful when {@link #send(double[], double[])} stamped the states.
     */
    public double lastRoundTripS() {
        return lastRoundTrip;
    }

    /** This arm. */
    public Arm arm() {
        return arm;
    }

    /**
     * Ask for the closest pair in the system's own elements in every answer from now on (flag
     * bit 2 of the JointStates; {@link Codec#setWantElements}): {@link StateCommand#hasElements()}
     * then holds for the answers of a server with a per-link system. Ask only of a server
     * that knows the flag: an older one drops the joint states and never answers (the
     * link watchdog then reports "no_answer").
     */
    public void setWantElements(boolean want) {
        codec.setWantElements(want);
    }

    /** The protocol version: 2 with a key, 1 without. */
    public int version() {
        return codec.version();
    }

    /** The current epoch (u32). */
    public long epoch() {
        return epoch;
    }

    /** The seq of the last joint state sent (0 before the first of this epoch). */
    public long seq() {
        return seq;
    }

    /** Datagrams sent. */
    public long sent() {
        return sent;
    }

    /** Valid answers accepted. */
    public long received() {
        return received;
    }

    /** ICMP port-unreachable reports seen (no server listening at the address). */
    public long refused() {
        return refused;
    }

    /** Datagrams the socket did not take (buffer full). */
    public long sendErrors() {
        return sendErrors;
    }

    /** Dropped answers by reason (a copy; reasons with no drop are absent). */
    public Map<Drop, Long> drops() {
        return new EnumMap<Drop, Long>(drops);
    }

    /** Dropped answers in all. */
    public long dropped() {
        long s = 0;
        for (long v : drops.values()) {
            s += v;
        }
        return s;
    }

    /** The local address this client sends from and receives on. */
    public InetSocketAddress localAddress() throws IOException {
        return (InetSocketAddress) channel.getLocalAddress();
    }

    /** The server's address. */
    public InetSocketAddress server() {
        return server;
    }

    /** Close the socket (idempotent). */
    @Override
    public void close() throws IOException {
        try {
            selector.close();
        } finally {
            channel.close();
        }
    }

    @Override
    public String toString() {
        return "MonitorClient(" + arm + " -> " + server + ", protocol " + codec.version()
            + ", epoch " + epoch + ", seq " + seq + ")";
    }
}
