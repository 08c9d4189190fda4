package dualarm.client;

import java.io.IOException;
import java.net.InetAddress;
import java.net.InetSocketAddress;
import java.nio.ByteBuffer;
import java.nio.channels.DatagramChannel;
import java.nio.charset.StandardCharsets;
import java.nio.file.Files;
import java.nio.file.Path;
import java.nio.file.Paths;
import java.nio.file.attribute.PosixFilePermissions;
import java.util.ArrayList;
import java.util.Arrays;
import java.util.List;
import java.util.Map;
import java.util.zip.CRC32;

/**
 * Offline tests of the Java client: docs/reference/protocol.md's worked examples byte for byte, every
 * drop reason, the session rules, the key file grammar, the link watchdog, and one loopback
 * exchange with a stand-in server. Exits 0 when every check passes, 1 otherwise.
 *
 * <p>Usage: {@code java -cp build dualarm.client.SelfTest PATH/TO/docs/protocol.md}
 */
public final class SelfTest {
    static final byte[] LEFT_KEY = TestCodec.counting(0x00, 32);
    static final byte[] RIGHT_KEY = TestCodec.counting(0x20, 32);
    static final double[] QL = {1.31, 1.28, 0.33, -0.8, -0.02, 1.35, 0.0};
    static final double[] QDL = {0.1, -0.05, 0.02, 0.0, 0.3, -0.2, 0.01};
    static final double[] QR = {-0.92, -0.13, 1.03, -0.92, -1.15, -0.35, 1.28};
    static final double D = 0.23836281036902893;

    private SelfTest() {
    }

    public static void main(String[] args) throws Exception {
        if (args.length != 1) {
            System.err.println("usage: java -cp build dualarm.client.SelfTest docs/reference/protocol.md");
            System.exit(2);
        }
        Check ck = new Check();
        List<byte[]> ex = dumps(Paths.get(args[0]));
        ck.equal(6, ex.size(), "hex dumps in docs/reference/protocol.md (v2 left, v2 right, v2 answer, "
            + "v1, v2 right asking for the links, v2 answer with the links)");
        if (ex.size() != 6) {
            System.exit(ck.finish("SelfTest"));
        }
        workedExamples(ck, ex);
        elementsExample(ck, ex.get(4), ex.get(5), ex.get(2));
        decodeDrops(ck, ex.get(2));
        sessionRules(ck, ex.get(2));
        keyFiles(ck);
        linkWatchdog(ck);
        guard(ck);
        loopback(ck);
        System.exit(ck.finish("SelfTest"));
    }

    /** The hex dumps of docs/reference/protocol.md (blocks whose first line is "0000  44 41 52 4d"), in order. */
    static List<byte[]> dumps(Path doc) throws IOException {
        List<String> lines = Files.readAllLines(doc, StandardCharsets.UTF_8);
        List<byte[]> out = new ArrayList<byte[]>();
        boolean inBlock = false;
        boolean first = false;
        boolean isDump = false;
        StringBuilder cur = new StringBuilder();
        for (String line : lines) {
            if (line.startsWith("```")) {
                if (inBlock && isDump) {
                    out.add(TestCodec.hex(cur.toString()));
                }
                inBlock = !inBlock;
                first = true;
                isDump = false;
                cur.setLength(0);
                continue;
            }
            if (!inBlock) {
                continue;
            }
            if (first) {
                isDump = line.startsWith("0000  44 41 52 4d");
                first = false;
            }
            if (isDump && line.matches("^[0-9a-f]{4}  .*")) {
                // the hex bytes end at the first gap of two or more blanks (the comment follows)
                cur.append(line.substring(6).split(" {2,}")[0].trim().replace(" ", ""));
            }
        }
        return out;
    }

    static void workedExamples(Check ck, List<byte[]> ex) {
        Codec left = new Codec(Arm.LEFT, LEFT_KEY);
        Codec right = new Codec(Arm.RIGHT, RIGHT_KEY);
        byte[] l = left.encodeJointState(42, 0x693E71A0L, 12.25, QL, QDL);
        ck.equal(TestCodec.hex(ex.get(0)), TestCodec.hex(l), "v2 left JointState, byte for byte");
        byte[] r = right.encodeJointState(17, 0x693E71A3L, 8.5, QR, null);
        ck.equal(TestCodec.hex(ex.get(1)), TestCodec.hex(r), "v2 right JointState, byte for byte");
        byte[] v1 = new Codec(Arm.LEFT, null).encodeJointState(1, 0x12345678L, 0.5,
            new double[] {0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.7}, null);
        ck.equal(TestCodec.hex(ex.get(3)), TestCodec.hex(v1), "v1 left JointState, byte for byte");
        CRC32 crc = new CRC32();
        crc.update("123456789".getBytes(StandardCharsets.US_ASCII));
        ck.equal(0xCBF43926L, crc.getValue(), "CRC-32 check value");

        // the answer to the right arm: decoded field by field ...
        byte[] a = ex.get(2);
        Decoded dec = right.decodeStateCommand(a, a.length);
        ck.that(dec.ok(), "the worked answer decodes: " + dec);
        StateCommand c = dec.command();
        if (c != null) {
            ck.equal(2, c.version(), "version");
            ck.equal(Arm.RIGHT, c.arm(), "addressee");
            ck.equal(9L, c.seq(), "seq");
            ck.equal(0x693E7204L, c.epoch(), "server epoch");
            ck.sameBits(100.125, c.t(), "t");
            ck.sameBits(D, c.distance(), "d");
            ck.sameBits(D - 0.14, c.clearance(), "dc");
            ck.sameBits(0.2, c.threshold(), "df");
            ck.sameBits(3000.0, c.stiffnessLeft(), "stiffness_left");
            ck.sameBits(1500.0, c.stiffnessRight(), "stiffness_right");
            ck.sameBits(1500.0, c.stiffness(), "stiffness of the addressee");
            ck.sameBits(8.5, c.tEcho(), "t_echo");
            ck.equal(42L, c.seqLeft(), "seq_left");
            ck.equal(17L, c.seqRight(), "seq_right");
            ck.equal(1234L, c.tick(), "tick");
            ck.equal(3, c.pairLeft(), "pair_left");
            ck.equal(1, c.pairRight(), "pair_right");
            ck.equal("DE-B'C'", c.pairName(), "pair name");
            ck.equal("detected", c.stateName(), "state");
            ck.equal("", c.faultName(), "fault");
            ck.equal("right", c.triggerName(), "trigger");
            ck.that(c.triggeredByAddressee(), "triggered by the addressee");
            ck.equal(Arrays.toString(new double[] {0, 0, 0}), Arrays.toString(c.forceLeft()),
                "force_left");
            ck.equal(Arrays.toString(new double[] {1.5, -2.0, 0.25}),
                Arrays.toString(c.force()), "force of the addressee");
        }
        // ... and re-encoded from those fields byte for byte (the test encoder of forgeries)
        TestCodec.Cmd w = workedCommand();
        ck.equal(TestCodec.hex(a), TestCodec.hex(TestCodec.encode(w, RIGHT_KEY)),
            "v2 answer re-encoded, byte for byte");
        // the left arm's codec cannot read it (addressed to the right arm)
        ck.equal(Drop.ARM, left.decodeStateCommand(a, a.length).drop(), "left codec: arm");
    }

    /** The worked example of the closest links (flag bit 2): the right JointState that asks
     * for them, the answer that carries them, and what the codec accepts and drops. */
    static void elementsExample(Check ck, byte[] js, byte[] answer, byte[] plain) {
        Codec right = new Codec(Arm.RIGHT, RIGHT_KEY);
        ck.that(!right.wantElements(), "a codec does not ask for the links by default");
        right.setWantElements(true);
        byte[] r = right.encodeJointState(17, 0x693E71A3L, 8.5, QR, null);
        ck.equal(TestCodec.hex(js), TestCodec.hex(r), "v2 right JointState asking for the links");
        ck.equal(0x04, r[7] & 0xFF, "flag bit 2");
        right.setWantElements(false);
        Decoded dec = right.decodeStateCommand(answer, answer.length);
        ck.that(dec.ok(), "the answer with the links decodes: " + dec);
        StateCommand c = dec.command();
        if (c != null) {
            ck.that(c.hasElements(), "hasElements");
            ck.equal(8, c.elementLeft(), "element_left (handle)");
            ck.equal(3, c.elementRight(), "element_right (lbr_link_3')");
            ck.equal("DE-B'C'", c.pairName(), "key segments of the links");
            ck.equal("detected", c.stateName(), "state");
            ck.sameBits(0.1607721547866143, c.distance(), "d");
            ck.sameBits(0.06177115478661424, c.clearance(), "dc");
            ck.sameBits(3000.0, c.stiffness(), "stiffness");
            ck.equal(TestCodec.hex(answer), TestCodec.hex(TestCodec.encode(TestCodec.fields(c),
                RIGHT_KEY)), "the answer with the links re-encoded, byte for byte");
        }
        Decoded p = right.decodeStateCommand(plain, plain.length);
        ck.that(p.ok() && !p.command().hasElements() && p.command().elementLeft() == -1
            && p.command().elementRight() == -1, "an answer without flag bit 2 has no links");
        TestCodec.Cmd w = workedCommand();
        w.flags = Codec.FLAG_ELEMENTS;
        w.elementLeft = -1;
        w.elementRight = -1;
        Decoded u = right.decodeStateCommand(TestCodec.encode(w, RIGHT_KEY), 176);
        ck.that(u.ok() && u.command().hasElements() && u.command().elementLeft() == -1,
            "unknown links (-1) are accepted");
        Object[][] bad = {
            {"element -2", -2, 0, 0, Codec.FLAG_ELEMENTS},
            {"element_right -3", 1, -3, 0, Codec.FLAG_ELEMENTS},
            {"byte 111 with flag bit 2", 1, 1, 1, Codec.FLAG_ELEMENTS},
            {"links without flag bit 2", 1, 1, 0, 0},
            {"bit 0 beside bit 2", 1, 1, 0, Codec.FLAG_ELEMENTS | 1},
        };
        for (Object[] cs : bad) {
            TestCodec.Cmd x = workedCommand();
            x.elementLeft = (Integer) cs[1];
            x.elementRight = (Integer) cs[2];
            x.reserved3 = (Integer) cs[3];
            x.flags = (Integer) cs[4];
            ck.equal(Drop.FLAGS, dropOf(right, TestCodec.encode(x, RIGHT_KEY)), "drop " + cs[0]);
        }
        // version 1 carries them too (bytes 109-110 before the CRC)
        TestCodec.Cmd v = workedCommand();
        v.flags = Codec.FLAG_ELEMENTS;
        v.elementLeft = 5;
        v.elementRight = 6;
        Decoded d1 = new Codec(Arm.RIGHT, null).decodeStateCommand(TestCodec.encode(v, null), 116);
        ck.that(d1.ok() && d1.command().elementLeft() == 5 && d1.command().elementRight() == 6,
            "v1 answer with the links: " + d1);
    }

    static TestCodec.Cmd workedCommand() {
        TestCodec.Cmd w = new TestCodec.Cmd();
        w.arm = 1;
        w.seq = 9;
        w.epoch = 0x693E7204L;
        w.t = 100.125;
        w.d = D;
        w.dc = D - 0.14;
        w.df = 0.2;
        w.kl = 3000.0;
        w.kr = 1500.0;
        w.tEcho = 8.5;
        w.seqLeft = 42;
        w.seqRight = 17;
        w.tick = 1234;
        w.pairLeft = 3;
        w.pairRight = 1;
        w.state = 1;
        w.trigger = 1;
        w.fr = new double[] {1.5, -2.0, 0.25};
        return w;
    }

    static void decodeDrops(Check ck, byte[] good) {
        Codec right = new Codec(Arm.RIGHT, RIGHT_KEY);
        TestCodec.Cmd w = workedCommand();
        Object[][] cases = {
            {"empty", new byte[0], Drop.SHORT},
            {"35 bytes", Arrays.copyOf(good, 35), Drop.SHORT},
            {"magic", flip(good, 0, 0x20), Drop.MAGIC},
            {"version 1 byte", set(good, 4, 1), Drop.VERSION},
            {"version 3", set(good, 4, 3), Drop.VERSION},
            {"a JointState", new Codec(Arm.RIGHT, RIGHT_KEY).encodeJointState(1, 1, 0, QR, null),
                Drop.TYPE},
            {"type 7", set(good, 5, 7), Drop.TYPE},
            {"truncated tag", Arrays.copyOf(good, 172), Drop.SHORT},
            {"one byte more", Arrays.copyOf(good, 177), Drop.LONG},
            {"to the left arm", set(good, 6, 0), Drop.ARM},
            {"arm 2", set(good, 6, 2), Drop.ARM},
            {"tag bit", flip(good, 175, 1), Drop.TAG},
            {"stiffness altered", flip(good, 70, 0x80), Drop.TAG},
            {"wrong key", TestCodec.encode(w, LEFT_KEY), Drop.TAG},
            {"v1 datagram", TestCodec.encode(w, null), Drop.VERSION},
        };
        for (Object[] cs : cases) {
            byte[] b = (byte[]) cs[1];
            ck.equal(cs[2], right.decodeStateCommand(b, b.length).drop(), "drop " + cs[0]);
        }
        // validly tagged, but bad contents
        Object[][] tagged = {
            {"flags 1", mod(w, "flags", 1), Drop.FLAGS},
            {"reserved", mod(w, "reserved", 1), Drop.FLAGS},
            {"reserved byte 109", mod(w, "reserved2", 1), Drop.FLAGS},
            {"state 4", mod(w, "state", 4), Drop.FLAGS},
            {"fault 13", mod(w, "fault", 13), Drop.FLAGS},
            {"trigger 3", mod(w, "trigger", 3), Drop.FLAGS},
            {"pair 4", mod(w, "pairLeft", 4), Drop.FLAGS},
            {"pair -2", mod(w, "pairRight", -2), Drop.FLAGS},
        };
        for (Object[] cs : tagged) {
            byte[] b = TestCodec.encode((TestCodec.Cmd) cs[1], RIGHT_KEY);
            ck.equal(cs[2], right.decodeStateCommand(b, b.length).drop(), "drop " + cs[0]);
        }
        TestCodec.Cmd x = w.copy();
        x.t = Double.NaN;
        ck.equal(Drop.NONFINITE, dropOf(right, TestCodec.encode(x, RIGHT_KEY)), "drop NaN t");
        x = w.copy();
        x.kr = Double.POSITIVE_INFINITY;
        ck.equal(Drop.NONFINITE, dropOf(right, TestCodec.encode(x, RIGHT_KEY)), "drop inf k");
        x = w.copy();
        x.df = Double.NaN;
        ck.equal(Drop.NONFINITE, dropOf(right, TestCodec.encode(x, RIGHT_KEY)), "drop NaN df");
        x = w.copy();
        x.fl = new double[] {0, Double.NaN, 0};
        ck.equal(Drop.NONFINITE, dropOf(right, TestCodec.encode(x, RIGHT_KEY)), "drop NaN force");
        // NaN d and dc are "unknown" (a fault), not a drop
        x = w.copy();
        x.d = Double.NaN;
        x.dc = Double.NaN;
        x.state = 2;
        x.fault = 5;
        x.pairLeft = -1;
        x.pairRight = -1;
        Decoded dd = right.decodeStateCommand(TestCodec.encode(x, RIGHT_KEY), 176);
        ck.that(dd.ok() && Double.isNaN(dd.command().clearance())
            && dd.command().faultName().equals("missing_left") && dd.command().pairName().isEmpty(),
            "NaN d/dc in a fault is accepted: " + dd);
        // the order: a validly tagged datagram with bad flags AND NaN t is "flags"
        x = w.copy();
        x.flags = 2;
        x.t = Double.NaN;
        ck.equal(Drop.FLAGS, dropOf(right, TestCodec.encode(x, RIGHT_KEY)), "flags before NaN");
        // version 1 (CRC): a corrupt byte is "crc", the other arm "arm" after every other check
        Codec v1 = new Codec(Arm.RIGHT, null);
        byte[] one = TestCodec.encode(w, null);
        ck.that(v1.decodeStateCommand(one, one.length).ok(), "v1 answer decodes");
        ck.that(Double.isNaN(v1.decodeStateCommand(one, one.length).command().force()[0]),
            "v1 has no forces (NaN)");
        ck.equal(Drop.CRC, dropOf(v1, flip(one, 40, 1)), "v1 drop crc");
        x = w.copy();
        x.arm = 0;
        ck.equal(Drop.ARM, dropOf(v1, TestCodec.encode(x, null)), "v1 drop other arm");
        x.flags = 1;
        ck.equal(Drop.FLAGS, dropOf(v1, TestCodec.encode(x, null)), "v1 other arm and flags");
        ck.equal(Drop.VERSION, dropOf(v1, good), "v1 codec drops v2");
        // arbitrary bytes never throw
        java.util.Random rng = new java.util.Random(20251214L);
        int thrown = 0;
        for (int i = 0; i < 20000; i++) {
            byte[] b = good.clone();
            int k = 1 + rng.nextInt(4);
            for (int j = 0; j < k; j++) {
                b[rng.nextInt(b.length)] ^= (byte) (1 + rng.nextInt(255));
            }
            int n = rng.nextInt(4) == 0 ? rng.nextInt(200) : b.length;
            try {
                Decoded r = right.decodeStateCommand(Arrays.copyOf(b, n), n);
                if (r.ok() && !Arrays.equals(Arrays.copyOf(b, n), good)) {
                    thrown++;  // an altered datagram must never pass
                }
            } catch (RuntimeException e) {
                thrown++;
            }
        }
        ck.equal(0, thrown, "20000 random alterations: none throws, none passes");
    }

    static Drop dropOf(Codec c, byte[] b) {
        return c.decodeStateCommand(b, b.length).drop();
    }

    static TestCodec.Cmd mod(TestCodec.Cmd w, String field, int v) {
        TestCodec.Cmd c = w.copy();
        if (field.equals("flags")) {
            c.flags = v;
        } else if (field.equals("reserved")) {
            c.reserved = v;
        } else if (field.equals("reserved2")) {
            c.reserved2 = v;
        } else if (field.equals("state")) {
            c.state = v;
        } else if (field.equals("fault")) {
            c.fault = v;
        } else if (field.equals("trigger")) {
            c.trigger = v;
        } else if (field.equals("pairLeft")) {
            c.pairLeft = v;
        } else if (field.equals("pairRight")) {
            c.pairRight = v;
        } else {
            throw new IllegalArgumentException(field);
        }
        return c;
    }

    static byte[] flip(byte[] b, int i, int mask) {
        byte[] c = b.clone();
        c[i] ^= (byte) mask;
        return c;
    }

    static byte[] set(byte[] b, int i, int v) {
        byte[] c = b.clone();
        c[i] = (byte) v;
        return c;
    }

    static void sessionRules(Check ck, byte[] good) throws IOException {
        try (MonitorClient c = new MonitorClient(Arm.RIGHT,
                new InetSocketAddress(InetAddress.getLoopbackAddress(), 9), RIGHT_KEY, 0.1, 5)) {
            TestCodec.Cmd w = workedCommand();
            // an answer to a joint state this client never sent (a replay of another
            // session's answer, valid tag) is dropped as echo
            ck.that(c.judge(good, good.length) == null, "an answer to no state sent: echo");
            ck.equal(Long.valueOf(1), c.drops().get(Drop.ECHO), "drops echo");
            ck.that(c.noAnswerReason().startsWith("no valid answer: 1 answers dropped ({echo=1}"),
                "why: " + c.noAnswerReason());
            c.send(QR, null, 8.5);  // the worked example's t_echo
            // the first valid answer is accepted whatever its epoch and seq
            ck.that(c.judge(good, good.length) != null, "first answer accepted (seq 9)");
            ck.that(c.judge(good, good.length) == null, "the same again: dropped");
            w.seq = 8;
            ck.that(c.judge(TestCodec.encode(w, RIGHT_KEY), 176) == null, "seq 8 after 9");
            w.seq = 10;
            ck.that(c.judge(TestCodec.encode(w, RIGHT_KEY), 176) != null, "seq 10 accepted");
            w.seq = 1000;
            w.epoch = 0x693E7203L;
            ck.that(c.judge(TestCodec.encode(w, RIGHT_KEY), 176) == null, "a lower server epoch");
            w.seq = 1;
            w.epoch = 0x693E7205L;
            ck.that(c.judge(TestCodec.encode(w, RIGHT_KEY), 176) != null,
                "a higher server epoch (a restart) accepted at seq 1");
            w.epoch = 0x693E7204L;
            w.seq = 11;
            ck.that(c.judge(TestCodec.encode(w, RIGHT_KEY), 176) == null,
                "the previous server run is now old_epoch");
            w.epoch = 0x693E7205L;
            w.seq = -1L;  // u64 max: above every seq
            ck.that(c.judge(TestCodec.encode(w, RIGHT_KEY), 176) != null, "seq 2^64-1 accepted");
            w.seq = 5;
            ck.that(c.judge(TestCodec.encode(w, RIGHT_KEY), 176) == null,
                "seq 5 after 2^64-1 (unsigned compare)");
            Map<Drop, Long> d = c.drops();
            ck.equal(Long.valueOf(3), d.get(Drop.OLD), "drops old");
            ck.equal(Long.valueOf(2), d.get(Drop.OLD_EPOCH), "drops old_epoch");
            ck.equal(4L, c.received(), "accepted");
            ck.equal(5L, c.epoch(), "explicit epoch");
            ck.equal(6L, c.restart(6), "restart with an epoch");
            ck.equal(0L, c.seq(), "seq from 1 again after restart");
            // a second session after restart still knows the server: its old answers are old
            w.seq = 3;
            ck.that(c.judge(TestCodec.encode(w, RIGHT_KEY), 176) == null,
                "restart keeps the server's epoch and seq");
        }
        // version 1: a different server epoch (lower or higher) is a new server run
        try (MonitorClient c = new MonitorClient(Arm.RIGHT,
                new InetSocketAddress(InetAddress.getLoopbackAddress(), 9), null)) {
            TestCodec.Cmd w = workedCommand();
            c.send(QR, null, 8.5);
            w.epoch = 100;
            ck.that(c.judge(TestCodec.encode(w, null), 116) != null, "v1 first");
            w.epoch = 99;
            ck.that(c.judge(TestCodec.encode(w, null), 116) != null, "v1 lower epoch accepted");
            ck.that(c.judge(TestCodec.encode(w, null), 116) == null, "v1 same seq: old");
            ck.that(c.epoch() != 0, "v1 random epoch non-zero");
        }
        long e1 = MonitorClient.newEpoch(Arm.LEFT);
        long e2 = MonitorClient.newEpoch(Arm.LEFT);
        long now = System.currentTimeMillis() / 1000L;
        ck.that(e2 == e1 + 1 || e2 > e1, "epochs of one arm increase within a second");
        ck.that(Math.abs(e1 - now) <= 2 || e1 > now, "epoch is the Unix time (or above)");
    }

    static void keyFiles(Check ck) throws IOException {
        String h = hex64("ab");
        String h2 = hex64("CD");
        Object[][] cases = {
            {"keygen's own format", "# dualarm key file\n# Secret\nleft " + h + "\nright " + h2
                + "\n", "left+right"},
            {"CRLF", "left " + h + "\r\nright " + h2 + "\r\n", "left+right"},
            {"CR only", "left " + h + "\rright " + h2, "left+right"},
            {"tabs and blanks", "\t left\t\t" + h + "  \n", "left"},
            {"upper-case hex", "right " + h2.toUpperCase() + "\n", "right"},
            {"indented comment", "   # c\nleft " + h + "\n", "left"},
            {"a form feed is not a line break", "left " + h + "\fright " + h2,
                "line 1: byte 0x0C is not allowed"},
            {"0x1f is not a blank", "left\u001f" + h + "\n", "line 1: byte 0x1F is not allowed"},
            {"a status line", "left " + h + "\nstatus " + h2 + "\n", "left"},
            {"status twice", "status " + h + "\nstatus " + h + "\n",
                "line 2: expected `left HEX`, `right HEX` or `status HEX`"},
            {"DEL in a comment", "# x\u007f\nleft " + h + "\n", "line 1: byte 0x7F"},
            {"no final newline", "left " + h, "left"},
            {"upper-case arm", "LEFT " + h + "\n", "line 1: expected `left HEX`"},
            {"trailing comment", "left " + h + " # c\n", "line 1: expected `left HEX`"},
            {"three fields", "left " + h + " x\n", "line 1: expected `left HEX`"},
            {"twice", "left " + h + "\nleft " + h + "\n", "line 2: expected `left HEX`"},
            {"63 digits", "left " + h.substring(1) + "\n", "line 1: expected 32 bytes"},
            {"0x prefix", "left 0x" + h.substring(2) + "\n", "line 1: expected 32 bytes"},
            {"NUL after", "left " + h + "\u0000\n", "line 1: byte 0x00 is not allowed"},
            {"g", "\n\nright " + h.substring(1) + "g\n", "line 3: expected 32 bytes"},
            {"empty", "", "holds no key"},
            {"comments only", "# nothing\n\n", "holds no key"},
        };
        for (Object[] cs : cases) {
            String want = (String) cs[2];
            String got;
            try {
                KeyFile kf = KeyFile.parse(((String) cs[1]).getBytes(StandardCharsets.ISO_8859_1),
                    "K");
                got = (kf.key(Arm.LEFT) != null ? "left" : "")
                    + (kf.key(Arm.LEFT) != null && kf.key(Arm.RIGHT) != null ? "+" : "")
                    + (kf.key(Arm.RIGHT) != null ? "right" : "");
                if (kf.key(Arm.LEFT) != null) {
                    ck.equal(h, TestCodec.hex(kf.key(Arm.LEFT)), cs[0] + ": left key bytes");
                }
                if (kf.key(Arm.RIGHT) != null) {
                    ck.equal(h2.toLowerCase(), TestCodec.hex(kf.key(Arm.RIGHT)),
                        cs[0] + ": right key bytes");
                }
                ck.that(!kf.toString().contains("ab") && kf.toString().contains("hidden"),
                    cs[0] + ": toString hides the keys");
            } catch (KeyFileException e) {
                got = e.getMessage();
                ck.that(!got.contains(h) && !got.contains("abab") && !got.contains("\n"),
                    cs[0] + ": one line, no key material: " + got);
            }
            ck.that(got.equals(want) || (!want.startsWith("left") && !want.startsWith("right")
                && got.contains(want)), "key file " + cs[0] + ": expected " + want + ", got "
                + got);
        }
        byte[] bom = ("\u00ef\u00bb\u00bfleft " + h + "\n").getBytes(StandardCharsets.ISO_8859_1);
        try {
            KeyFile.parse(bom, "K");
            ck.that(false, "a BOM is refused");
        } catch (KeyFileException e) {
            ck.that(e.getMessage().contains("byte-order mark"), "BOM message: " + e.getMessage());
        }
        try {
            KeyFile kf = KeyFile.parse(("left " + h + "\nright " + h2 + "\nstatus " + h
                + "\n").getBytes(StandardCharsets.US_ASCII), "K");
            ck.equal(h, TestCodec.hex(kf.statusKey()), "the status key");
            ck.that(kf.toString().equals("KeyFile(left, right, status: hidden)"),
                "toString names the keys: " + kf);
        } catch (KeyFileException e) {
            ck.that(false, "keygen's three lines: " + e.getMessage());
        }
        // files: permissions, not a regular file, missing, the arm's key missing
        Path dir = Files.createTempDirectory("dualarm-keys");
        try {
            Path f = dir.resolve("keys");
            Files.write(f, ("left " + h + "\n").getBytes(StandardCharsets.US_ASCII));
            boolean posix = Files.getFileAttributeView(f,
                java.nio.file.attribute.PosixFileAttributeView.class) != null;
            if (posix) {
                Files.setPosixFilePermissions(f, PosixFilePermissions.fromString("rw-r--r--"));
                ck.that(message(f, Arm.LEFT).contains("accessible by group or others (mode 0644)"),
                    "group-readable file refused");
                Files.setPosixFilePermissions(f, PosixFilePermissions.fromString("rw-------"));
            }
            ck.equal(h, TestCodec.hex(KeyFile.load(f, Arm.LEFT)), "load the left key");
            ck.that(message(f, Arm.RIGHT).contains("has no key for the right arm"),
                "no right key");
            ck.that(message(dir, Arm.LEFT).contains("is not a regular file"), "a directory");
            ck.that(message(dir.resolve("none"), Arm.LEFT).contains("No such file"), "missing");
            Files.delete(f);
        } finally {
            Files.delete(dir);
        }
    }

    static String message(Path p, Arm a) {
        try {
            KeyFile.load(p, a);
            return "(loaded)";
        } catch (KeyFileException e) {
            return e.getMessage();
        }
    }

    /** 32 bytes as hex: {@code pair} 31 times, then "01" (a key must not be one byte
     * repeated for the loader). */
    static String hex64(String pair) {
        StringBuilder sb = new StringBuilder();
        for (int i = 0; i < 31; i++) {
            sb.append(pair);
        }
        return sb.append("01").toString();
    }

    static void linkWatchdog(Check ck) throws IOException {
        try (DatagramChannel sink = DatagramChannel.open()) {
            sink.bind(new InetSocketAddress(InetAddress.getLoopbackAddress(), 0));
            InetSocketAddress at = (InetSocketAddress) sink.getLocalAddress();
            try (MonitorClient c = new MonitorClient(Arm.LEFT, at, LEFT_KEY, 0.25, -1)) {
                long t0 = System.nanoTime();
                ck.equal("", c.linkFault(t0), "no fault before the first send");
                ck.that(!c.linkUp(), "link not up before an answer");
                c.send(QL, null, 8.5);
                long t1 = System.nanoTime();
                ck.equal("", c.linkFault(t1), "no fault right after the first send");
                ck.equal("no_answer", c.linkFault(t1 + 300_000_000L),
                    "no answer for 0.3 s > 0.25 s: no_answer");
                TestCodec.Cmd w = workedCommand();
                w.arm = 0;
                w.trigger = 0;
                byte[] ans = TestCodec.encode(w, LEFT_KEY);
                ck.that(c.judge(ans, ans.length) != null, "an answer");
                ck.that(c.linkUp(), "link up after an answer");
                long judged = c.lastJudgedNs();
                long t2 = c.lastAnswerNs();
                ck.that(judged > 0 && judged <= t2, "the judged state was sent before the answer");
                ck.equal("", c.linkFault(judged + 200_000_000L), "0.2 s after the state: alive");
                ck.equal("no_answer", c.linkFault(t2 + 300_000_000L), "0.3 s after: no_answer");
            }
            // late answers: they keep coming, but judged a state sent 0.3 s before
            try (MonitorClient c = new MonitorClient(Arm.LEFT, at, LEFT_KEY, 0.25, -1)) {
                c.send(QL, null, 8.5);
                try {
                    Thread.sleep(300);
                } catch (InterruptedException e) {
                    Thread.currentThread().interrupt();
                }
                c.send(QL, null, 9.5);  // this one never reaches the monitor
                TestCodec.Cmd w = workedCommand();
                w.arm = 0;
                w.trigger = 0;
                byte[] ans = TestCodec.encode(w, LEFT_KEY);
                ck.that(c.judge(ans, ans.length) != null, "a late answer is still an answer");
                ck.equal("stale_answer", c.linkFault(c.lastAnswerNs()),
                    "its state is 0.3 s old > 0.25 s: stale_answer");
                ck.that(!c.linkUp(), "a stale answer is no live link");
                ck.equal("stale_answer", new Guard(5000.0).update(c).reason(),
                    "Guard: fail-safe on a stale answer");
                ck.that(c.noAnswerReason().contains("judge joint states older than the "
                    + "watchdog"), "why: " + c.noAnswerReason());
            }
            try (MonitorClient c = new MonitorClient(Arm.LEFT, at, LEFT_KEY, 0.25, -1)) {
                c.send(QL, null, 5.0);
                try {
                    c.send(QL, null, 5.0);
                    ck.that(false, "a repeated t is refused");
                } catch (IllegalArgumentException e) {
                    ck.that(e.getMessage().contains("t must increase"), e.getMessage());
                }
                ck.equal(1L, c.seq(), "the refused joint state is not sent");
            }
            try {
                new MonitorClient(Arm.LEFT, at, LEFT_KEY, 100, -1).close();
                ck.that(false, "a watchdog of 100 s (ms meant) is refused");
            } catch (IllegalArgumentException e) {
                ck.that(e.getMessage().contains("milliseconds given?"), e.getMessage());
            }
        }
    }

    static void guard(Check ck) {
        Guard g = new Guard(5000.0);
        Codec right = new Codec(Arm.RIGHT, RIGHT_KEY);
        Guard.Decision d = g.update(null, "", false);
        ck.that(d.failSafe() && d.hold() && d.changed() && d.stiffness() == 5000.0
            && d.reason().equals("no answer yet"), "before the first answer: fail-safe " + d);
        TestCodec.Cmd w = workedCommand();
        StateCommand det = right.decodeStateCommand(TestCodec.encode(w, RIGHT_KEY), 176).command();
        d = g.update(det, "", true);
        ck.that(!d.failSafe() && !d.hold() && d.changed() && d.stiffness() == 1500.0
            && d.force()[0] == 1.5 && d.reason().isEmpty(), "detected: the right arm's 1500 " + d);
        d = g.update(det, "", true);
        ck.that(!d.changed(), "the same stiffness again: not changed");
        d = g.update(det, "no_answer", true);
        ck.that(d.failSafe() && d.hold() && d.changed() && d.stiffness() == 5000.0
            && d.force()[0] == 0.0 && d.reason().equals("no_answer"), "silent server " + d);
        w.state = StateCommand.FAULT;
        w.fault = 10;
        w.kl = 3000.0;
        w.kr = 3000.0;
        StateCommand flt = right.decodeStateCommand(TestCodec.encode(w, RIGHT_KEY), 176).command();
        d = g.update(flt, "", true);
        ck.that(!d.failSafe() && d.hold() && d.stiffness() == 3000.0
            && d.reason().equals("fault stale_left"), "a fault: hold, stiff " + d);
        w.state = StateCommand.STOP;
        w.fault = 0;
        d = g.update(right.decodeStateCommand(TestCodec.encode(w, RIGHT_KEY), 176).command(), "",
            true);
        ck.that(d.hold() && !d.changed() && d.reason().equals("stop"), "stop: hold " + d);
        StateCommand v1 = new Codec(Arm.RIGHT, null).decodeStateCommand(
            TestCodec.encode(workedCommand(), null), 116).command();
        d = g.update(v1, "", true);
        ck.that(d.force()[0] == 0.0 && d.force()[2] == 0.0, "version 1: no force " + d);
        try {
            new Guard(Double.NaN);
            ck.that(false, "a NaN fail-safe stiffness is refused");
        } catch (IllegalArgumentException e) {
            ck.that(e.getMessage().contains("failSafeStiffness"), e.getMessage());
        }
        try {
            new Guard(3.0);
            ck.that(false, "a fail-safe stiffness of 3 N/m (kN/m meant) is refused");
        } catch (IllegalArgumentException e) {
            ck.that(e.getMessage().contains("kN/m given?"), e.getMessage());
        }
    }

    /** One exchange with a stand-in server on loopback: the bytes sent, the answer received. */
    static void loopback(Check ck) throws IOException {
        try (DatagramChannel srv = DatagramChannel.open()) {
            srv.bind(new InetSocketAddress(InetAddress.getLoopbackAddress(), 0));
            InetSocketAddress at = (InetSocketAddress) srv.getLocalAddress();
            try (MonitorClient c = new MonitorClient(Arm.RIGHT, at, RIGHT_KEY, 1.0, 0x693E71A3L)) {
                ck.equal(1L, c.send(QR, null, 8.5), "first seq is 1");
                ByteBuffer in = ByteBuffer.allocate(2048);
                srv.configureBlocking(true);
                java.net.SocketAddress from = srv.receive(in);
                byte[] got = Arrays.copyOf(in.array(), in.position());
                byte[] want = new Codec(Arm.RIGHT, RIGHT_KEY).encodeJointState(1, 0x693E71A3L,
                    8.5, QR, null);
                ck.equal(TestCodec.hex(want), TestCodec.hex(got), "the datagram on the wire");
                ck.equal(c.localAddress(), from, "sent from the client's socket");
                TestCodec.Cmd w = workedCommand();
                srv.send(ByteBuffer.wrap(TestCodec.encode(w, LEFT_KEY)), from);  // wrong key
                srv.send(ByteBuffer.wrap(TestCodec.encode(w, RIGHT_KEY)), from);
                StateCommand a = c.receive(5.0);
                ck.that(a != null && a.seq() == 9 && a.stiffness() == 1500.0,
                    "the answer received: " + a);
                ck.equal(Long.valueOf(1), c.drops().get(Drop.TAG), "the forged one dropped");
                ck.that(c.lastRoundTripS() > -1e9, "a round trip is computed");
                ck.that(c.receive(0.0) == null && c.poll() == null, "nothing more queued");
            }
        }
    }
}
