package dualarm.client;

import java.nio.ByteBuffer;
import java.nio.ByteOrder;
import java.security.InvalidKeyException;
import java.security.NoSuchAlgorithmException;
import java.util.zip.CRC32;
import javax.crypto.Mac;
import javax.crypto.ShortBufferException;
import javax.crypto.spec.SecretKeySpec;

/**
 * One arm's wire format (docs/reference/protocol.md): JointState encoding with its HMAC tag (version 2)
 * or CRC-32 (version 1), and the structural checks and decoding of a StateCommand.
 *
 * <p>With a key the codec speaks version 2 (HMAC-SHA256 truncated to 16 bytes), without
 * (key null) version 1 (CRC-32, loopback only, unauthenticated). It keeps one
 * {@link Mac} instance and scratch buffers, so encoding allocates nothing; it is not
 * thread-safe (one codec per thread). The session checks (sequence numbers, epochs) are
 * {@link MonitorClient}'s; this class checks single datagrams only and never throws on
 * received bytes.
 */
public final class Codec {
    /** ASCII "DARM". */
    static final byte[] MAGIC = {'D', 'A', 'R', 'M'};
    /** Header bytes. */
    public static final int HEADER_SIZE = 32;
    /** Bytes of the truncated HMAC-SHA256 tag of version 2. */
    public static final int TAG_SIZE = 16;
    /** JointState bytes, version 2. */
    public static final int JOINT_STATE_SIZE_V2 = 160;
    /** JointState bytes, version 1. */
    public static final int JOINT_STATE_SIZE_V1 = 148;
    /** StateCommand bytes, version 2. */
    public static final int STATE_COMMAND_SIZE_V2 = 176;
    /** StateCommand bytes, version 1. */
    public static final int STATE_COMMAND_SIZE_V1 = 116;
    /** Smallest datagram that is not "short" before its type is known: header + 4. */
    static final int MIN_SIZE = HEADER_SIZE + 4;
    /** Message type of a JointState (arm to server). */
    public static final int TYPE_JOINT_STATE = 1;
    /** Message type of a StateCommand (server to arm). */
    public static final int TYPE_STATE_COMMAND = 2;
    /** JointState flag bit 0: the qdot field holds velocities. */
    public static final int FLAG_VELOCITY = 0x01;
    /**
     * Flag bit 2: in a JointState "send me the elements" (the closest pair in the system's own
     * elements); in a StateCommand "bytes 109 and 110 hold them" (the closest left and right
     * link of a per-link system, i8 each, -1 unknown).
     */
    public static final int FLAG_ELEMENTS = 0x04;
    /** Joints per arm. */
    public static final int JOINTS = 7;

    private final Arm arm;
    private final int version;
    private final Mac mac;
    private boolean wantElements;
    private final CRC32 crc = new CRC32();
    private final byte[] tagOut = new byte[32];
    private final byte[] buf = new byte[JOINT_STATE_SIZE_V2];
    private final ByteBuffer bb = ByteBuffer.wrap(buf).order(ByteOrder.LITTLE_ENDIAN);

    /**
     * A codec for one arm.
     *
     * @param arm the arm this controller is
     * @param key this arm's key (at least 16 bytes; a key file's is 32): version 2; null:
     *     version 1 (unauthenticated)
     * @throws IllegalArgumentException for a key shorter than 16 bytes
     */
    public Codec(Arm arm, byte[] key) {
        if (arm == null) {
            throw new IllegalArgumentException("arm must be LEFT or RIGHT, got null");
        }
        this.arm = arm;
        if (key == null) {
            this.version = 1;
            this.mac = null;
        } else {
            if (key.length < 16) {
                throw new IllegalArgumentException("the " + arm + " key must have at least 16 "
                    + "bytes (a key file holds 32), got " + key.length);
            }
            this.version = 2;
            this.mac = newMac(key);
        }
    }

    static Mac newMac(byte[] key) {
        try {
            Mac m = Mac.getInstance("HmacSHA256");
            m.init(new SecretKeySpec(key, "HmacSHA256"));
            return m;
        } catch (NoSuchAlgorithmException | InvalidKeyException e) {
            // every Java SE platform has HmacSHA256 (a required algorithm)
            throw new IllegalStateException("HmacSHA256 is not available: " + e, e);
        }
    }

    /** The arm of this codec. */
    public Arm arm() {
        return arm;
    }

    /**
     * Ask for the closest pair in the system's own elements (flag bit 2 of every JointState
     * encoded from now on): a server with a per-link system then sends its closest links
     * ({@link StateCommand#elementLeft()}). A server that predates the flag drops these joint
     * states (reason "flags"): ask only of one that knows it. Default: false (the bytes of
     * a client that never asks).
     */
    public void setWantElements(boolean want) {
        this.wantElements = want;
    }

    /** True when the JointStates ask for the elements ({@link #setWantElements}). */
    public boolean wantElements() {
        return wantElements;
    }

    /** 2 with a key, 1 without. */
    public int version() {
        return version;
    }

    /** Bytes of this codec's JointState (160 or 148). */
    public int jointStateSize() {
        return version == 2 ? JOINT_STATE_SIZE_V2 : JOINT_STATE_SIZE_V1;
    }

    /** Bytes of this codec's StateCommand (176 or 116). */
    public int stateCommandSize() {
        return version == 2 ? STATE_COMMAND_SIZE_V2 : STATE_COMMAND_SIZE_V1;
    }

    // -- sealing -----------------------------------------------------------------------------

    /**
     * Write the tag (version 2) or CRC (version 1) of {@code data[0..bodyLen)} at
     * {@code data[bodyLen..]}; returns the datagram's length (bodyLen + 16 or + 4).
     */
    public int seal(byte[] data, int bodyLen) {
        if (version == 2) {
            computeTag(data, bodyLen);
            System.arraycopy(tagOut, 0, data, bodyLen, TAG_SIZE);
            return bodyLen + TAG_SIZE;
        }
        crc.reset();
        crc.update(data, 0, bodyLen);
        long c = crc.getValue();
        data[bodyLen] = (byte) c;
        data[bodyLen + 1] = (byte) (c >>> 8);
        data[bodyLen + 2] = (byte) (c >>> 16);
        data[bodyLen + 3] = (byte) (c >>> 24);
        return bodyLen + 4;
    }

    private void computeTag(byte[] data, int bodyLen) {
        mac.update(data, 0, bodyLen);
        try {
            mac.doFinal(tagOut, 0);
        } catch (ShortBufferException e) {
            throw new IllegalStateException(e);  // tagOut holds the 32 bytes of SHA-256
        }
    }

    /** Version 2: the tag of data[0..n-16) equals data[n-16..n), compared in constant time. */
    private boolean tagMatches(byte[] data, int n) {
        int body = n - TAG_SIZE;
        computeTag(data, body);
        int diff = 0;
        for (int i = 0; i < TAG_SIZE; i++) {
            diff |= tagOut[i] ^ data[body + i];
        }
        return diff == 0;
    }

    private boolean crcMatches(byte[] data, int n) {
        crc.reset();
        crc.update(data, 0, n - 4);
        long stored = (data[n - 4] & 0xFFL) | (data[n - 3] & 0xFFL) << 8
            | (data[n - 2] & 0xFFL) << 16 | (data[n - 1] & 0xFFL) << 24;
        return crc.getValue() == stored;
    }

    // -- JointState --------------------------------------------------------------------------

    /**
     * Encode one JointState of this codec's arm into {@code out} (at least
     * {@link #jointStateSize()} bytes); returns its length (160, or 148 in version 1).
     *
     * @param seq sequence number (u64; 1, 2, 3, ... within an epoch)
     * @param epoch the sender's session id (u32: 0 .. 2^32 - 1)
     * @param t sender timestamp, s, on this controller's monotonic clock
     * @param q 7 joint angles, rad, joint 1 first
     * @param qdot 7 joint velocities, rad/s, or null (no velocities: flag bit 0 clear, zeros sent)
     * @throws IllegalArgumentException for a q/qdot of another length, an epoch outside u32,
     *     or an {@code out} too small. Values are not range-checked (the server drops NaN and
     *     angles outside the limits).
     */
    public int encodeJointState(byte[] out, long seq, long epoch, double t, double[] q,
                                double[] qdot) {
        if (q == null || q.length != JOINTS) {
            throw new IllegalArgumentException("q must hold 7 joint angles (rad), got "
                + (q == null ? "null" : q.length + " values"));
        }
        if (qdot != null && qdot.length != JOINTS) {
            throw new IllegalArgumentException("qdot must hold 7 joint velocities (rad/s) or "
                + "be null, got " + qdot.length + " values");
        }
        if (epoch < 0 || epoch > 0xFFFFFFFFL) {
            throw new IllegalArgumentException("epoch must be in [0, 2^32), got " + epoch);
        }
        int size = jointStateSize();
        if (out.length < size) {
            throw new IllegalArgumentException("out must hold " + size + " bytes, got "
                + out.length);
        }
        bb.clear();
        bb.put(MAGIC);
        bb.put((byte) version);
        bb.put((byte) TYPE_JOINT_STATE);
        bb.put((byte) arm.id());
        bb.put((byte) ((qdot != null ? FLAG_VELOCITY : 0) | (wantElements ? FLAG_ELEMENTS : 0)));
        bb.putLong(seq);
        bb.putInt((int) epoch);
        bb.putInt(0);
        bb.putDouble(t);
        for (int j = 0; j < JOINTS; j++) {
            bb.putDouble(q[j]);
        }
        for (int j = 0; j < JOINTS; j++) {
            bb.putDouble(qdot != null ? qdot[j] : 0.0);
        }
        int n = seal(buf, bb.position());
        System.arraycopy(buf, 0, out, 0, n);
        return n;
    }

    /** {@link #encodeJointState(byte[], long, long, double, double[], double[])} into a new array. */
    public byte[] encodeJointState(long seq, long epoch, double t, double[] q, double[] qdot) {
        byte[] out = new byte[jointStateSize()];
        encodeJointState(out, seq, epoch, t, q, qdot);
        return out;
    }

    // -- StateCommand ------------------------------------------------------------------------

    /**
     * Check one received datagram {@code data[0..n)} as a StateCommand for this arm and decode
     * it. Checks (the first that fails is the reason): short, magic, version, type, short,
     * long; version 2: arm, tag; version 1: crc, arm (0 or 1); then flags, nonfinite (t),
     * flags (codes, reserved, pair, elements), nonfinite (df, stiffness, forces); version 1:
     * arm (this
     * arm). Sequence numbers and epochs are not checked here ({@link MonitorClient}).
     * Never throws for any bytes (n is clamped to data.length).
     */
    public Decoded decodeStateCommand(byte[] data, int n) {
        if (data == null) {
            return Decoded.of(Drop.SHORT);
        }
        n = Math.max(0, Math.min(n, data.length));
        if (n < MIN_SIZE) {
            return Decoded.of(Drop.SHORT);
        }
        for (int i = 0; i < 4; i++) {
            if (data[i] != MAGIC[i]) {
                return Decoded.of(Drop.MAGIC);
            }
        }
        if ((data[4] & 0xFF) != version) {
            return Decoded.of(Drop.VERSION);
        }
        int type = data[5] & 0xFF;
        if (type != TYPE_STATE_COMMAND) {
            return Decoded.of(Drop.TYPE);
        }
        int size = stateCommandSize();
        if (n < size) {
            return Decoded.of(Drop.SHORT);
        }
        if (n > size) {
            return Decoded.of(Drop.LONG);
        }
        int armId = data[6] & 0xFF;
        if (version == 2) {
            if (armId != arm.id()) {
                return Decoded.of(Drop.ARM);  // this controller holds only its own key
            }
            if (!tagMatches(data, n)) {
                return Decoded.of(Drop.TAG);
            }
        } else {
            if (!crcMatches(data, n)) {
                return Decoded.of(Drop.CRC);
            }
            if (armId > 1) {
                return Decoded.of(Drop.ARM);
            }
        }
        ByteBuffer b = ByteBuffer.wrap(data, 0, n).order(ByteOrder.LITTLE_ENDIAN);
        int flags = data[7] & 0xFF;
        long seq = b.getLong(8);
        long epoch = b.getInt(16) & 0xFFFFFFFFL;
        int reserved = b.getInt(20);
        double t = b.getDouble(24);
        if ((flags & ~FLAG_ELEMENTS) != 0 || reserved != 0) {
            return Decoded.of(Drop.FLAGS);
        }
        if (!Double.isFinite(t)) {
            return Decoded.of(Drop.NONFINITE);
        }
        double d = b.getDouble(32);
        double dc = b.getDouble(40);
        double df = b.getDouble(48);
        double kl = b.getDouble(56);
        double kr = b.getDouble(64);
        double tEcho = b.getDouble(72);
        long seqLeft = b.getLong(80);
        long seqRight = b.getLong(88);
        long tick = b.getLong(96);
        int pairLeft = data[104];         // i8
        int pairRight = data[105];
        int state = data[106] & 0xFF;
        int fault = data[107] & 0xFF;
        int trigger = data[108] & 0xFF;
        boolean hasElements = (flags & FLAG_ELEMENTS) != 0;
        int elementLeft = hasElements ? data[109] : -1;    // i8
        int elementRight = hasElements ? data[110] : -1;
        int reserved2 = hasElements ? (data[111] & 0xFF)
            : (data[109] & 0xFF) | (data[110] & 0xFF) | (data[111] & 0xFF);
        if (state >= StateCommand.STATES.length || fault >= StateCommand.FAULTS.length
                || trigger >= StateCommand.TRIGGERS.length || reserved2 != 0) {
            return Decoded.of(Drop.FLAGS);
        }
        if (elementLeft < -1 || elementRight < -1) {
            return Decoded.of(Drop.FLAGS);
        }
        if (pairLeft < -1 || pairLeft > 3 || pairRight < -1 || pairRight > 3) {
            return Decoded.of(Drop.FLAGS);
        }
        if (!Double.isFinite(df) || !Double.isFinite(kl) || !Double.isFinite(kr)) {
            return Decoded.of(Drop.NONFINITE);
        }
        double[] fl = new double[3];
        double[] fr = new double[3];
        if (version == 2) {
            for (int i = 0; i < 3; i++) {
                fl[i] = b.getDouble(112 + 8 * i);
                fr[i] = b.getDouble(136 + 8 * i);
                if (!Double.isFinite(fl[i]) || !Double.isFinite(fr[i])) {
                    return Decoded.of(Drop.NONFINITE);
                }
            }
        } else {
            for (int i = 0; i < 3; i++) {
                fl[i] = Double.NaN;
                fr[i] = Double.NaN;
            }
            if (armId != arm.id()) {
                return Decoded.of(Drop.ARM);
            }
        }
        return Decoded.of(new StateCommand(version, Arm.ofId(armId), seq, epoch, t, d, dc, df,
            kl, kr, tEcho, seqLeft, seqRight, tick, pairLeft, pairRight, state, fault, trigger,
            fl, fr, hasElements, elementLeft, elementRight));
    }
}
