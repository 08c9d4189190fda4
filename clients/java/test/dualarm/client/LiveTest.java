package dualarm.client;

import java.io.IOException;
import java.io.PrintWriter;
import java.net.InetAddress;
import java.net.InetSocketAddress;
import java.nio.ByteBuffer;
import java.nio.channels.DatagramChannel;
import java.nio.charset.StandardCharsets;
import java.nio.file.Files;
import java.nio.file.Path;
import java.nio.file.Paths;
import java.util.ArrayList;
import java.util.Arrays;
import java.util.HashMap;
import java.util.LinkedHashMap;
import java.util.List;
import java.util.Map;
import java.util.TreeSet;

/**
 * Both arms' controllers against a live {@code dualarm monitor} (protocol 2): genuine joint
 * states with every answer checked, forged and altered joint states the server must drop, an
 * arm restart, and forged answers the client must drop. Writes {@code sent.csv},
 * {@code answers.csv} (every accepted answer, raw and decoded, doubles as raw bits) and
 * {@code summary.json} into OUTDIR for tests/service/test_java_client.py to compare with the
 * monitor's log and statistics and with the Python decoder. Exits 1 on any failed check.
 *
 * <p>Usage: {@code java -cp build dualarm.client.LiveTest HOST PORT KEYFILE OUTDIR ROUNDS}
 * (the key file must hold both arms' keys; the monitor runs with the default policy
 * {@code paper} and a watchdog timeout long enough for the loop, e.g. {@code --timeout 1}).
 */
public final class LiveTest {
    static final double[] QL = {1.31, 1.28, 0.33, -0.8, -0.02, 1.35, 0.0};
    static final double[] QR = {-0.92, -0.13, 1.03, -0.92, -1.15, -0.35, 1.28};
    static final double[] QDL = {0.1, -0.05, 0.02, 0.0, 0.3, -0.2, 0.01};
    static final double K_SAFE = 100.0;
    static final double K_STIFF = 3000.0;
    static final double WAIT_S = 10.0;

    final Check ck = new Check();
    final MonitorClient[] cl = new MonitorClient[2];
    final byte[][] keys = new byte[2][];
    final Codec[] codecs = new Codec[2];
    final Guard[] guards = {new Guard(5000.0), new Guard(5000.0)};
    final PrintWriter sentCsv;
    final PrintWriter answersCsv;
    /** t sent per arm, per epoch and seq: "epoch/seq" -> t. */
    final List<Map<String, Double>> tSent = new ArrayList<Map<String, Double>>();
    final long[] genuine = new long[2];
    final long[] lastSeqAnswer = new long[2];
    final long[] answers = new long[2];
    final long[] ownTicks = new long[2];
    final TreeSet<Long> ticks = new TreeSet<Long>();
    final byte[][] lastAnswerRaw = new byte[2][];
    final byte[][] firstAnswerRaw = new byte[2][];
    final List<byte[]> sentRaw = new ArrayList<byte[]>();  // the left arm's genuine datagrams
    final Map<String, Integer> serverForgeries = new LinkedHashMap<String, Integer>();
    final Map<String, Integer> clientForgeries = new LinkedHashMap<String, Integer>();
    long serverEpoch = -1;
    long negativeZeroForces;
    long watchdogAnswers;

    LiveTest(Path outdir) throws IOException {
        sentCsv = new PrintWriter(Files.newBufferedWriter(outdir.resolve("sent.csv"),
            StandardCharsets.US_ASCII));
        answersCsv = new PrintWriter(Files.newBufferedWriter(outdir.resolve("answers.csv"),
            StandardCharsets.US_ASCII));
        sentCsv.println("arm,epoch,seq,t,velocities,q1,q2,q3,q4,q5,q6,q7");
        answersCsv.println("arm,raw,seq,epoch,t,d,dc,df,stiffness_left,stiffness_right,t_echo,"
            + "seq_left,seq_right,tick,pair_left,pair_right,state,fault,trigger,"
            + "fl_x,fl_y,fl_z,fr_x,fr_y,fr_z");
        tSent.add(new HashMap<String, Double>());
        tSent.add(new HashMap<String, Double>());
    }

    public static void main(String[] args) throws Exception {
        if (args.length != 5) {
            System.err.println("usage: java -cp build dualarm.client.LiveTest HOST PORT KEYFILE "
                + "OUTDIR ROUNDS");
            System.exit(2);
        }
        InetSocketAddress server = new InetSocketAddress(InetAddress.getByName(args[0]),
            Integer.parseInt(args[1]));
        Path keyFile = Paths.get(args[2]);
        Path outdir = Paths.get(args[3]);
        int rounds = Integer.parseInt(args[4]);
        LiveTest lt = new LiveTest(outdir);
        int rc;
        try {
            lt.run(server, keyFile, rounds, outdir);
        } finally {
            lt.sentCsv.close();
            lt.answersCsv.close();
        }
        rc = lt.ck.finish("LiveTest");
        System.exit(rc);
    }

    static double[] pose(double[] base, int i) {
        double x = 0.8 + 0.2 * (0.5 - 0.5 * Math.cos(2 * Math.PI * i / 50.0));
        double[] q = new double[7];
        for (int j = 0; j < 7; j++) {
            q[j] = base[j] * x;
        }
        return q;
    }

    void run(InetSocketAddress server, Path keyFile, int rounds, Path outdir) throws Exception {
        for (Arm a : Arm.values()) {
            keys[a.id()] = KeyFile.load(keyFile, a);
            codecs[a.id()] = new Codec(a, keys[a.id()]);
            cl[a.id()] = new MonitorClient(a, server, keys[a.id()], 0.5, -1);
        }
        try {
            for (int i = 1; i <= rounds; i++) {
                if (i == rounds / 2) {
                    forgeToServer(server);
                }
                for (Arm a : Arm.values()) {
                    if (a == Arm.RIGHT && i == 3 * rounds / 4) {
                        // the right controller restarts: a new, higher epoch, seq from 1
                        // (every earlier answer has been received, so what follows is new)
                        long before = cl[1].epoch();
                        long after = cl[1].restart();
                        ck.that(after > before, "the right arm's new epoch is higher");
                    }
                    double[] q = pose(a == Arm.LEFT ? QL : QR, i);
                    double[] qd = a == Arm.LEFT ? QDL : null;
                    if (!exchange(a, q, qd)) {
                        return;
                    }
                }
            }
            long[] dropsBefore = {cl[0].dropped(), cl[1].dropped()};
            ck.equal(0L, dropsBefore[0] + dropsBefore[1], "no genuine answer was dropped");
            forgeToClient();
            silentServer();
            // the monitor's answers to both arms were all received, none twice
            for (Arm a : Arm.values()) {
                ck.equal(lastSeqAnswer[a.id()], answers[a.id()], a + ": answers seq 1.."
                    + answers[a.id()]);
            }
            long first = ticks.isEmpty() ? 0 : ticks.first();
            long last = ticks.isEmpty() ? 0 : ticks.last();
            ck.that(first == 1 && last - first + 1 == ticks.size(), "ticks 1.." + last
                + " without a gap (" + ticks.size() + " seen)");
            writeSummary(outdir);
        } finally {
            for (MonitorClient c : cl) {
                if (c != null) {
                    c.close();
                }
            }
        }
    }

    /** Send one genuine joint state of arm a; wait for its tick's answer on both arms. */
    boolean exchange(Arm a, double[] q, double[] qd) throws IOException {
        MonitorClient c = cl[a.id()];
        double t = System.nanoTime() * 1e-9;
        long seq = c.send(q, qd, t);
        genuine[a.id()]++;
        tSent.get(a.id()).put(c.epoch() + "/" + seq, t);
        StringBuilder row = new StringBuilder();
        row.append(a).append(',').append(c.epoch()).append(',').append(seq).append(',')
            .append(bits(t)).append(',').append(qd != null ? 1 : 0);
        for (double x : q) {
            row.append(',').append(bits(x));
        }
        sentCsv.println(row);
        if (a == Arm.LEFT) {
            sentRaw.add(codecs[0].encodeJointState(seq, c.epoch(), t, q, qd));
        }
        StateCommand own = awaitAnswer(a, seq, -1);
        if (own == null) {
            return false;
        }
        Guard.Decision d = guards[a.id()].update(c);
        ck.that(!d.failSafe() && d.stiffness() == own.stiffness()
            && d.hold() == (own.state() == StateCommand.FAULT), a + ": the guard follows the "
            + "answer: " + d + " for " + own);
        Arm o = a.other();
        if (genuine[o.id()] > 0) {
            return awaitAnswer(o, -1, own.tick()) != null;
        }
        return true;
    }

    /** Receive answers on arm a until the one for own seq (or tick), checking each. */
    StateCommand awaitAnswer(Arm a, long seq, long tick) throws IOException {
        MonitorClient c = cl[a.id()];
        while (true) {
            StateCommand m = c.receive(WAIT_S);
            if (m == null) {
                ck.that(false, a + ": no answer within " + WAIT_S + " s (seq " + seq + ", tick "
                    + tick + ")");
                return null;
            }
            record(a, m);
            if (seq >= 0 && m.trigger() == a.id() && m.seqOf(a) == seq) {
                return m;
            }
            if (tick >= 0 && m.tick() == tick) {
                return m;
            }
        }
    }

    void record(Arm a, StateCommand m) {
        byte[] raw = cl[a.id()].lastDatagram();
        int i = a.id();
        if (firstAnswerRaw[i] == null) {
            firstAnswerRaw[i] = raw;
        }
        lastAnswerRaw[i] = raw;
        answers[i]++;
        ck.equal(lastSeqAnswer[i] + 1, m.seq(), a + ": answer seq +1");
        lastSeqAnswer[i] = m.seq();
        if (serverEpoch < 0) {
            serverEpoch = m.epoch();
        }
        ck.equal(serverEpoch, m.epoch(), a + ": one server epoch");
        ck.equal(a, m.arm(), "addressee");
        ticks.add(m.tick());
        if (m.trigger() == StateCommand.TRIGGER_WATCHDOG) {
            watchdogAnswers++;
        } else if (m.trigger() == a.id()) {
            ownTicks[i]++;
        }
        // t_echo is the t of the addressee's joint state this tick used
        MonitorClient c = cl[i];
        Double t = tSent.get(i).get(c.epoch() + "/" + m.seqOf(a));
        ck.that(t != null && Double.doubleToRawLongBits(t) == Double.doubleToRawLongBits(
            m.tEcho()), a + ": t_echo is the t of seq " + m.seqOf(a) + " (" + m.tEcho() + ")");
        // the paper policy: stiff when detected or in a fault, compliant when safe; one value
        boolean stiff = m.state() == StateCommand.DETECTED || m.state() == StateCommand.FAULT;
        ck.that(m.stiffnessLeft() == m.stiffnessRight(), "one stiffness for both arms");
        ck.that(m.stiffness() == (stiff ? K_STIFF : K_SAFE), a + ": stiffness " + m.stiffness()
            + " in state " + m.stateName());
        if (m.fault() == 0) {
            ck.that(m.state() == (m.clearance() < m.threshold() ? StateCommand.DETECTED
                : StateCommand.SAFE), "state follows dc < df: " + m);
        } else {
            ck.equal(StateCommand.FAULT, m.state(), "a fault is the fault state");
        }
        for (double f : m.forceLeft()) {
            ck.that(f == 0.0, "no force (paper policy)");
            negativeZeroForces += Double.doubleToRawLongBits(f) == Long.MIN_VALUE ? 1 : 0;
        }
        for (double f : m.forceRight()) {
            ck.that(f == 0.0, "no force (paper policy)");
            negativeZeroForces += Double.doubleToRawLongBits(f) == Long.MIN_VALUE ? 1 : 0;
        }
        StringBuilder row = new StringBuilder();
        row.append(a).append(',').append(TestCodec.hex(raw)).append(',')
            .append(Long.toUnsignedString(m.seq())).append(',').append(m.epoch()).append(',')
            .append(bits(m.t())).append(',').append(bits(m.distance())).append(',')
            .append(bits(m.clearance())).append(',').append(bits(m.threshold())).append(',')
            .append(bits(m.stiffnessLeft())).append(',').append(bits(m.stiffnessRight()))
            .append(',').append(bits(m.tEcho())).append(',')
            .append(Long.toUnsignedString(m.seqLeft())).append(',')
            .append(Long.toUnsignedString(m.seqRight())).append(',')
            .append(Long.toUnsignedString(m.tick())).append(',').append(m.pairLeft()).append(',')
            .append(m.pairRight()).append(',').append(m.stateName()).append(',')
            .append(m.faultName()).append(',').append(m.triggerName());
        for (double f : m.forceLeft()) {
            row.append(',').append(bits(f));
        }
        for (double f : m.forceRight()) {
            row.append(',').append(bits(f));
        }
        answersCsv.println(row);
    }

    static String bits(double x) {
        return String.format("%016x", Double.doubleToRawLongBits(x));
    }

    void note(Map<String, Integer> m, String reason) {
        Integer k = m.get(reason);
        m.put(reason, k == null ? 1 : k + 1);
    }

    /** The monitor goes silent (no more joint states): both links time out, both guards fail safe. */
    void silentServer() throws Exception {
        for (MonitorClient c : cl) {
            c.poll();
        }
        long t0 = System.nanoTime();
        Thread.sleep(700);  // > the clients' 0.5 s link watchdog, measured on the same clock
        for (Arm a : Arm.values()) {
            MonitorClient c = cl[a.id()];
            ck.that(System.nanoTime() - t0 > 500_000_000L, "slept past the watchdog");
            ck.equal("no_answer", c.linkFault(), a + ": a silent monitor is a link fault");
            ck.that(!c.linkUp(), a + ": link down");
            Guard.Decision d = guards[a.id()].update(c);
            ck.that(d.failSafe() && d.hold() && d.stiffness() == 5000.0
                && d.reason().equals("no_answer"), a + ": the guard fails safe: " + d);
        }
    }

    /** Forged and altered joint states: the monitor must drop each (checked by the caller). */
    void forgeToServer(InetSocketAddress server) throws IOException {
        MonitorClient left = cl[0];
        byte[] good = sentRaw.get(sentRaw.size() - 1);
        byte[] earlier = sentRaw.get(sentRaw.size() - 5);
        long epoch = left.epoch();
        long seq = left.seq();
        double[] q = pose(QL, 1);
        Codec lc = codecs[0];
        List<Object[]> f = new ArrayList<Object[]>();
        f.add(new Object[] {"tag", SelfTest.flip(good, 159, 0x01)});
        f.add(new Object[] {"tag", SelfTest.flip(good, 40, 0x10)});  // q1 altered, tag kept
        f.add(new Object[] {"tag", new Codec(Arm.LEFT, keys[1]).encodeJointState(seq + 1, epoch,
            0.0, q, null)});                                          // the right arm's key
        f.add(new Object[] {"tag", SelfTest.set(good, 6, 1)});         // posing as the right arm
        f.add(new Object[] {"short", Arrays.copyOf(good, 159)});
        f.add(new Object[] {"short", Arrays.copyOf(good, 35)});
        f.add(new Object[] {"long", Arrays.copyOf(good, 161)});
        f.add(new Object[] {"magic", SelfTest.flip(good, 1, 0x20)});
        f.add(new Object[] {"version", new Codec(Arm.LEFT, null).encodeJointState(seq + 1, epoch,
            0.0, q, null)});
        f.add(new Object[] {"type", TestCodec.reseal(SelfTest.set(good, 5, 2), 144, Arm.LEFT,
            keys[0])});
        f.add(new Object[] {"arm", TestCodec.reseal(SelfTest.set(good, 6, 2), 144, Arm.LEFT,
            keys[0])});
        f.add(new Object[] {"flags", TestCodec.reseal(SelfTest.set(good, 7, 3), 144, Arm.LEFT,
            keys[0])});
        f.add(new Object[] {"flags", TestCodec.reseal(SelfTest.set(good, 21, 1), 144, Arm.LEFT,
            keys[0])});
        double[] nan = q.clone();
        nan[3] = Double.NaN;
        f.add(new Object[] {"nonfinite", lc.encodeJointState(seq + 1, epoch, 0.0, nan, null)});
        double[] far = q.clone();
        far[0] = Math.toRadians(171.0);
        f.add(new Object[] {"limit", lc.encodeJointState(seq + 1, epoch, 0.0, far, null)});
        f.add(new Object[] {"duplicate", good});
        f.add(new Object[] {"old", earlier});
        f.add(new Object[] {"old_epoch", lc.encodeJointState(seq + 1, epoch - 1, 0.0, q, null)});
        for (Object[] x : f) {
            byte[] b = (byte[]) x[1];
            left.sendRaw(b, b.length);
            note(serverForgeries, (String) x[0]);
        }
        // a stranger (another socket, a key of its own) posing as the left arm, newer epoch
        byte[] strangerKey = TestCodec.counting(0x55, 32);
        try (MonitorClient stranger = new MonitorClient(Arm.LEFT, server, strangerKey, 0.5,
                epoch + 1000)) {
            for (int k = 0; k < 5; k++) {
                stranger.send(q, null);
                note(serverForgeries, "tag");
            }
            ck.that(stranger.receive(0.2) == null, "the stranger gets no answer");
        }
    }

    /** Forged, replayed and altered answers sent to the left arm's socket; then a sentinel. */
    void forgeToClient() throws IOException {
        MonitorClient left = cl[0];
        byte[] good = lastAnswerRaw[0];
        byte[] earlier = firstAnswerRaw[0];
        byte[] toRight = lastAnswerRaw[1];
        byte[] k = keys[0];
        Decoded g = codecs[0].decodeStateCommand(good, good.length);
        StateCommand gc = g.command();
        TestCodec.Cmd w = TestCodec.fields(gc);
        List<Object[]> f = new ArrayList<Object[]>();
        f.add(new Object[] {"old", good});
        f.add(new Object[] {"old", earlier});
        f.add(new Object[] {"tag", SelfTest.flip(good, 175, 0x80)});
        f.add(new Object[] {"tag", SelfTest.flip(good, 60, 0x01)});   // stiffness_left altered
        TestCodec.Cmd x = w.copy();
        x.seq = gc.seq() + 1;
        x.kl = 100.0;
        x.kr = 100.0;
        x.state = 0;
        f.add(new Object[] {"tag", TestCodec.encode(x, TestCodec.counting(0x77, 32))});
        f.add(new Object[] {"arm", toRight});
        f.add(new Object[] {"short", Arrays.copyOf(good, 175)});
        f.add(new Object[] {"long", Arrays.copyOf(good, 177)});
        f.add(new Object[] {"type", sentRaw.get(sentRaw.size() - 1)});
        f.add(new Object[] {"version", TestCodec.encode(x, null)});
        f.add(new Object[] {"magic", SelfTest.flip(good, 3, 0x01)});
        x = w.copy();
        x.epoch = gc.epoch() - 1;
        x.seq = gc.seq() + 100;
        f.add(new Object[] {"old_epoch", TestCodec.encode(x, k)});
        x = w.copy();
        x.seq = gc.seq() + 1;
        x.state = 9;
        f.add(new Object[] {"flags", TestCodec.encode(x, k)});
        x.state = 0;
        x.kl = Double.NaN;
        f.add(new Object[] {"nonfinite", TestCodec.encode(x, k)});
        try (DatagramChannel attacker = DatagramChannel.open()) {
            attacker.bind(new InetSocketAddress(InetAddress.getLoopbackAddress(), 0));
            InetSocketAddress to = left.localAddress();
            for (Object[] y : f) {
                attacker.send(ByteBuffer.wrap((byte[]) y[1]), to);
                note(clientForgeries, (String) y[0]);
            }
            // the sentinel: a valid answer above every seq (only a key holder can make one)
            x = w.copy();
            x.seq = gc.seq() + 1000;
            x.tick = gc.tick() + 1000;
            attacker.send(ByteBuffer.wrap(TestCodec.encode(x, k)), to);
            StateCommand s;
            do {
                s = left.receive(WAIT_S);
                if (s != null && s.seq() != x.seq) {
                    ck.that(s.trigger() == StateCommand.TRIGGER_WATCHDOG && s.epoch() == gc.epoch(),
                        "only a watchdog answer of the monitor may come in between: " + s);
                }
            } while (s != null && s.seq() != x.seq);
            ck.that(s != null, "the sentinel answer is accepted after the forgeries");
        }
        Map<Drop, Long> d = left.drops();
        for (Map.Entry<String, Integer> e : clientForgeries.entrySet()) {
            Long got = null;
            for (Drop r : Drop.values()) {
                if (r.reason().equals(e.getKey())) {
                    got = d.get(r);
                }
            }
            ck.equal(Long.valueOf(e.getValue()), got, "client drops " + e.getKey());
        }
        long total = 0;
        for (int v : clientForgeries.values()) {
            total += v;
        }
        ck.equal(total, left.dropped(), "client drops in all");
    }

    void writeSummary(Path outdir) throws IOException {
        StringBuilder sb = new StringBuilder("{\n");
        sb.append("  \"genuine\": {\"left\": ").append(genuine[0]).append(", \"right\": ")
            .append(genuine[1]).append("},\n");
        sb.append("  \"answers\": {\"left\": ").append(answers[0]).append(", \"right\": ")
            .append(answers[1]).append("},\n");
        sb.append("  \"own_ticks\": {\"left\": ").append(ownTicks[0]).append(", \"right\": ")
            .append(ownTicks[1]).append("},\n");
        sb.append("  \"watchdog_answers\": ").append(watchdogAnswers).append(",\n");
        sb.append("  \"ticks\": ").append(ticks.size()).append(",\n");
        sb.append("  \"server_epoch\": ").append(serverEpoch).append(",\n");
        sb.append("  \"negative_zero_forces\": ").append(negativeZeroForces).append(",\n");
        sb.append("  \"server_forgeries\": ").append(json(serverForgeries)).append(",\n");
        sb.append("  \"client_forgeries\": ").append(json(clientForgeries)).append(",\n");
        sb.append("  \"datagrams_sent\": {\"left\": ").append(cl[0].sent())
            .append(", \"right\": ").append(cl[1].sent()).append("}\n}\n");
        Files.write(outdir.resolve("summary.json"), sb.toString().getBytes(StandardCharsets.US_ASCII));
    }

    static String json(Map<String, Integer> m) {
        StringBuilder sb = new StringBuilder("{");
        for (Map.Entry<String, Integer> e : m.entrySet()) {
            if (sb.length() > 1) {
                sb.append(", ");
            }
            sb.append('"').append(e.getKey()).append("\": ").append(e.getValue());
        }
        return sb.append('}').toString();
    }
}
